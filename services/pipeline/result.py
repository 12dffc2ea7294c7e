"""The result document (``posetrellis run --out RESULT.json``, the API's result download)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import JOINT_NAMES, POSE_NAMES
from services.pipeline.evaluate import summarize
from services.pipeline.records import PersonAnswer

RESULT_VERSION = 1


def _joints(a: NDArray[np.float64] | None) -> dict[str, list[float]] | None:
    return None if a is None else {n: [float(x) for x in row] for n, row in zip(JOINT_NAMES, a, strict=True)}


def _angles(a: NDArray[np.float64] | None) -> dict[str, float] | None:
    return None if a is None else {n: float(x) for n, x in zip(POSE_NAMES, a, strict=True)}


def build_result(
    answers: Sequence[PersonAnswer],
    indices: Sequence[int],
    config: Mapping[str, Any],
    sequence: Mapping[str, Any],
    seconds_total: float,
    job: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble the result document from the answers (one per person and frame).

    ``summary.mean_error_cm`` / ``std_error_cm`` are the Eq. 8 errors over every person-frame
    with a pose and ground truth (null when none); ``seconds_per_triplet`` is the compute time
    per frame (all stages, all cameras), ``seconds_total / len(indices)``.
    """
    by_frame: dict[int, list[PersonAnswer]] = {int(i): [] for i in indices}
    for a in answers:
        by_frame.setdefault(int(a.frame_index), []).append(a)
    frames = []
    for i in sorted(by_frame):
        people = []
        for a in sorted(by_frame[i], key=lambda x: x.person_id):
            people.append(
                {
                    "id": int(a.person_id),
                    "joints": _joints(a.online.joints),
                    "angles": _angles(a.online.angles),
                    "root": [float(x) for x in a.online.root],
                    "error_cm": a.online.error_cm,
                    "root_error_cm": a.root_error_cm,
                    "smoothed": None
                    if a.smoothed is None or a.smoothed.joints is None
                    else {"joints": _joints(a.smoothed.joints), "error_cm": a.smoothed.error_cm},
                    "log_likelihood": a.log_likelihood,
                    "candidates": int(a.candidate_count),
                }
            )
        frames.append({"index": i, "people": people})
    mean, std, n = summarize([a.online.error_cm for a in answers])
    rmean, rstd, rn = summarize([a.root_error_cm for a in answers])
    smean, sstd, _ = summarize([None if a.smoothed is None else a.smoothed.error_cm for a in answers])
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
            "person_frames": len(answers),
            "seconds_per_triplet": seconds_total / max(len(indices), 1),
        },
        "frames": frames,
    }
