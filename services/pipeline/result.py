"""The result document (``posetrellis run --out RESULT.json``, the API's result download)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from services.body.model import JOINT_NAMES, POSE_NAMES
from services.pipeline.evaluate import summarize

RESULT_VERSION = 1


def build_result(
    rows: Sequence[Mapping[str, Any]],
    indices: Sequence[int],
    config: Mapping[str, Any],
    sequence: Mapping[str, Any],
    seconds_total: float,
    job: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble the result document from result rows (one per person and frame).

    ``summary.mean_error_cm`` / ``std_error_cm`` are the Eq. 8 errors over every person-frame
    with a pose and ground truth (null when none); ``seconds_per_triplet`` is the compute time
    per frame (all stages, all cameras), ``seconds_total / len(indices)``.
    """
    by_frame: dict[int, list[Mapping[str, Any]]] = {i: [] for i in indices}
    for r in rows:
        by_frame.setdefault(int(r["frame_index"]), []).append(r)
    frames = []
    for i in sorted(by_frame):
        people = []
        for r in sorted(by_frame[i], key=lambda x: x["person_id"]):
            joints = r.get("joints")
            angles = r.get("angles")
            people.append(
                {
                    "id": int(r["person_id"]),
                    "joints": None if joints is None else dict(zip(JOINT_NAMES, joints, strict=True)),
                    "angles": None if angles is None else dict(zip(POSE_NAMES, angles, strict=True)),
                    "root": r["root"],
                    "error_cm": r.get("error_cm"),
                    "root_error_cm": r.get("root_error_cm"),
                    "smoothed": None
                    if r.get("smoothed_joints") is None
                    else {
                        "joints": dict(zip(JOINT_NAMES, r["smoothed_joints"], strict=True)),
                        "error_cm": r.get("smoothed_error_cm"),
                    },
                    "log_likelihood": r.get("log_likelihood"),
                    "candidates": int(r.get("candidate_count", 0)),
                }
            )
        frames.append({"index": i, "people": people})
    mean, std, n = summarize([r.get("error_cm") for r in rows])
    rmean, rstd, rn = summarize([r.get("root_error_cm") for r in rows])
    smean, sstd, _ = summarize([r.get("smoothed_error_cm") for r in rows])
    return {
        "version": RESULT_VERSION,
        "sequence": dict(sequence),
        "config": dict(config),
        "job": None if job is None else dict(job),
        "summary": {
            "mean_error_cm": mean,
            "std_error_cm": std,
            "evaluated_person_frames": n,
            "smoothed_mean_error_cm": smean,
            "smoothed_std_error_cm": sstd,
            "root_mean_error_cm": rmean,
            "root_std_error_cm": rstd,
            "root_evaluated_person_frames": rn,
            "frames": len(frames),
            "person_frames": len(rows),
            "seconds_per_triplet": seconds_total / max(len(indices), 1),
        },
        "frames": frames,
    }
