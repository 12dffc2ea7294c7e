"""The two stages of a job, as pure functions over frames and per-frame payloads.

Stage 1 (:func:`detect_chunk`) runs per chunk of frames, in parallel: pre-processing (people,
regions of interest, scale, edges) and, as those stages land, hypothesis generation and
verification of the detections. Its per-frame output is a JSON payload.

Stage 2 (:class:`TrajectoryStage`) runs once per sequence, in frame order: it associates people
across frames (ids), and selects each person's answer per frame (for ``s-det``, the best
verified hypothesis; the List Viterbi window slots in here), emitting result rows as it goes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import forward_kinematics, joint_distance
from services.geometry.camera import Rig
from services.hypotheses import Library, generate_candidates
from services.pipeline.config import PipelineConfig
from services.pipeline.evaluate import match_people
from services.pipeline.track import Tracker
from services.preprocess import preprocess_chunk
from services.verify import Measurer, Verified, VerifyConfig, observe, verify

ReadFrame = Callable[[str, int], NDArray[np.uint8]]

_MEASURERS: dict[VerifyConfig, Measurer] = {}


def _measurer(config: PipelineConfig) -> Measurer:
    """One measurer (its mesh) per process and verification configuration."""
    key = config.verify
    if key not in _MEASURERS:
        if len(_MEASURERS) >= 8:
            _MEASURERS.clear()
        _MEASURERS[key] = Measurer(config.verify)
    return _MEASURERS[key]


def _finite(values: NDArray[np.float64]) -> list[Any]:
    return [None if not np.isfinite(v) else round(float(v), 4) for v in values]


def verified_payload(v: Verified, keep: int) -> dict[str, Any]:
    """The JSON form of a person's verified hypotheses (the best ``keep``)."""
    n = min(len(v), keep)
    return {
        "poses": np.round(v.poses[:n], 6).tolist(),
        "roots": np.round(v.roots[:n], 6).tolist(),
        "log_likelihood": _finite(v.log_likelihood[:n]),
        "shape_distance": _finite(v.shape_distance[:n]),
        "cameras": [int(x) for x in v.cameras[:n]],
        "part_log_likelihood": [_finite(row) for row in v.part_log_likelihood[:n]],
        "candidate_rank": [int(x) for x in v.index[:n]],
        "stats": {k: (round(float(x), 3) if isinstance(x, float) else x) for k, x in v.stats.items()},
    }


def detect_chunk(
    read_frame: ReadFrame,
    rig: Rig,
    chunk: Sequence[int],
    all_indices: Sequence[int],
    config: PipelineConfig,
    backgrounds: Mapping[str, Sequence[NDArray[np.uint8]]] | None = None,
    library: Library | None = None,
) -> list[dict[str, Any]]:
    """Stage 1 for a contiguous chunk of frame indices.

    Pre-processing, then (with a ``library``) single-view hypothesis generation and multi-view
    verification of the best ``config.verify.max_hypotheses`` candidates: each person's best
    ``config.keep_candidates`` candidates (poses, roots, matching scores) and best
    ``config.verify.keep`` verified hypotheses (:func:`verified_payload`) go into the payload.

    Returns
    -------
    list of dict, one per frame: ``frame_index``, ``payload`` (JSON-ready: ``people`` with
    ``position``, ``lower``, ``upper``, ``height_m``, ``n_voxels``, ``views``, ``candidates`` and
    ``hypotheses``;
    ``timings_ms``), ``candidate_count`` and ``seconds`` (compute time of the frame).
    """
    if (library is None) != (config.library is None):
        raise ValueError("detect_chunk needs the library exactly when the configuration names one")
    start = time.perf_counter()
    frames = preprocess_chunk(read_frame, rig, list(chunk), list(all_indices), config.preprocess, backgrounds)
    candidates: list[dict[int, Any]] = []
    verified: list[dict[int, Verified]] = []
    if library is not None:
        candidates = [generate_candidates(fp, rig, library, config.hypotheses) for fp in frames]
        measurer = _measurer(config)
        m = config.verify.max_hypotheses
        for fp, cands in zip(frames, candidates, strict=True):
            verified.append(
                {
                    pid: verify(
                        observe(fp, pid, rig, config.verify),
                        c.poses[:m],
                        c.roots[:m],
                        config.likelihoods,
                        config.verify,
                        measurer,
                    )
                    for pid, c in cands.items()
                }
            )
    total = time.perf_counter() - start
    rows = []
    for k, fp in enumerate(frames):
        people = []
        counts = 0
        for person in fp.people:
            kept: dict[str, Any] = {"poses": [], "roots": [], "scores": []}
            if candidates and person.id in candidates[k]:
                c = candidates[k][person.id]
                n = min(len(c), config.keep_candidates)
                counts += len(c)
                kept = {
                    "poses": np.round(c.poses[:n], 6).tolist(),
                    "roots": np.round(c.roots[:n], 6).tolist(),
                    "scores": np.round(c.scores[:n], 6).tolist(),
                    "total": len(c),
                }
            hyps: dict[str, Any] = {"poses": [], "roots": []}
            if verified and person.id in verified[k]:
                hyps = verified_payload(verified[k][person.id], config.verify.keep)
            views = [
                {
                    "camera": v.camera,
                    "bbox": [int(x) for x in v.bbox],
                    "scale": float(v.scale),
                    "visible": bool(v.visible),
                }
                for v in fp.views
                if v.person == person.id
            ]
            people.append(
                {
                    "id": int(person.id),
                    "position": [float(x) for x in person.position],
                    "lower": [float(x) for x in person.lower],
                    "upper": [float(x) for x in person.upper],
                    "height_m": float(person.height_m),
                    "n_voxels": int(person.n_voxels),
                    "views": views,
                    "candidates": kept,
                    "hypotheses": hyps,
                }
            )
        rows.append(
            {
                "frame_index": int(fp.index),
                "payload": {"people": people, "timings_ms": {k: float(v) for k, v in fp.timings_ms.items()}},
                "candidate_count": counts,
                "seconds": total / max(len(frames), 1),
            }
        )
    return rows


class TrajectoryStage:
    """Stage 2: consumes stage-1 payloads in frame order and emits result rows.

    Parameters
    ----------
    config : PipelineConfig
    groundtruth : callable, optional
        ``groundtruth(index) -> {person id: (8, 3) array}`` for errors; None without ground truth.
    """

    def __init__(
        self,
        config: PipelineConfig,
        groundtruth: Callable[[int], Mapping[int, NDArray[np.float64]]] | None = None,
    ) -> None:
        self.config = config
        self.groundtruth = groundtruth
        self.tracker = Tracker(config.track.max_step_m)
        self.last_index: int | None = None

    def step(self, frame_index: int, payload: Mapping[str, Any]) -> list[dict[str, Any]]:
        """Result rows of one frame (one per person); frames must come in ascending order.

        Each row's ``seconds`` is this stage's compute time for that person.
        """
        if self.last_index is not None and frame_index <= self.last_index:
            raise ValueError(f"frames must come in ascending order: {frame_index} after {self.last_index}")
        self.last_index = frame_index
        start = time.perf_counter()
        people = list(payload.get("people", []))
        roots = np.array([p["position"] for p in people], dtype=np.float64).reshape(-1, 3)
        ids = self.tracker.step(roots)
        # s-det: each person's best verified hypothesis
        answers: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = []
        scores: list[float | None] = []
        for p in people:
            cand = p.get("hypotheses") or {}
            ll = cand.get("log_likelihood") or [None]
            scores.append(ll[0] if cand.get("poses") else None)
            if cand.get("poses"):
                answers.append(
                    (np.asarray(cand["poses"][0], dtype=np.float64), np.asarray(cand["roots"][0], dtype=np.float64))
                )
            else:
                answers.append(None)
        answer_roots = np.array(
            [a[1] if a is not None else roots[k] for k, a in enumerate(answers)], dtype=np.float64
        ).reshape(-1, 3)
        truth = dict(self.groundtruth(frame_index)) if self.groundtruth is not None else {}
        true_ids = sorted(truth)
        true_roots = np.array([truth[t][0] for t in true_ids], dtype=np.float64).reshape(-1, 3)
        matched = dict(match_people(answer_roots, true_roots))
        rows = []
        for k, person in enumerate(people):
            answer = answers[k]
            joints = None if answer is None else forward_kinematics(answer[0], answer[1])[0]
            root_err = err = None
            if k in matched:
                truth_joints = truth[true_ids[matched[k]]]
                root_err = float(np.linalg.norm(answer_roots[k] - true_roots[matched[k]]) * 100.0)
                if joints is not None:
                    err = float(joint_distance(joints, truth_joints) * 100.0)
            rows.append(
                {
                    "frame_index": int(frame_index),
                    "person_id": int(ids[k]),
                    "root": [float(x) for x in answer_roots[k]],
                    "angles": None if answer is None else [float(x) for x in answer[0]],
                    "joints": None if joints is None else np.asarray(joints).tolist(),
                    "error_cm": err,
                    "root_error_cm": root_err,
                    "smoothed_root": None,
                    "smoothed_angles": None,
                    "smoothed_joints": None,
                    "smoothed_error_cm": None,
                    "log_likelihood": scores[k],
                    "candidate_count": int((person.get("candidates") or {}).get("total", 0)),
                    "seconds": (time.perf_counter() - start) / max(len(people), 1),
                }
            )
        return sorted(rows, key=lambda r: r["person_id"])
