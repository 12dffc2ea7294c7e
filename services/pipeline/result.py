"""The result document (``posetrellis run --out RESULT.json``, the API's result download)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import JOINT_NAMES, POSE_NAMES
from services.pipeline.evaluate import error_statistics, miss_counts
from services.pipeline.records import FrameEvaluation, PersonAnswer

RESULT_VERSION = 1


def _joints(a: NDArray[np.float64] | None) -> dict[str, list[float]] | None:
    return None if a is None else {n: [float(x) for x in row] for n, row in zip(JOINT_NAMES, a, strict=True)}


def _angles(a: NDArray[np.float64] | None) -> dict[str, float] | None:
    return None if a is None else {n: float(x) for n, x in zip(POSE_NAMES, a, strict=True)}


def summary_of(
    answers: Sequence[PersonAnswer],
    evaluations: Sequence[FrameEvaluation] | None,
    n_frames: int,
    seconds_total: float,
) -> dict[str, Any]:
    """The summary of a job's answers: errors with misses counted, and the compute time per triplet.

    ``mean_error_cm`` (and ``std``, ``median``, ``p90``, ``under_10cm``: the fraction under 10 cm) are
    the Eq. 8 errors over the *answered* true person-frames (those matched to an answer with a pose,
    roots within 1 m); ``person_frames_truth``, ``answered``, ``missed``, ``false_answers`` and
    ``miss_rate`` say what the mean leaves out (null without ground truth). ``seconds_per_triplet`` is
    the compute time per frame (all stages, all cameras), ``seconds_total / n_frames``.
    """
    online = error_statistics([a.online.error_cm for a in answers])
    smoothed = error_statistics([None if a.smoothed is None else a.smoothed.error_cm for a in answers])
    root = error_statistics([a.root_error_cm for a in answers])
    counts: dict[str, Any] = (
        miss_counts(evaluations)
        if evaluations is not None
        else dict.fromkeys(("person_frames_truth", "answered", "missed", "false_answers", "miss_rate"))
    )
    return {
        "mean_error_cm": online["mean"],
        "std_error_cm": online["std"],
        "median_error_cm": online["median"],
        "p90_error_cm": online["p90"],
        "under_10cm": online["under_10"],
        "evaluated_person_frames": online["n"],
        **counts,
        "smoothed_mean_error_cm": smoothed["mean"],
        "smoothed_std_error_cm": smoothed["std"],
        "smoothed_median_error_cm": smoothed["median"],
        "smoothed_p90_error_cm": smoothed["p90"],
        "root_mean_error_cm": root["mean"],
        "root_std_error_cm": root["std"],
        "root_evaluated_person_frames": root["n"],
        "frames": n_frames,
        "person_frames": len(answers),
        "seconds_per_triplet": seconds_total / max(n_frames, 1),
    }


def build_result(
    answers: Sequence[PersonAnswer],
    evaluations: Sequence[FrameEvaluation] | None,
    indices: Sequence[int],
    config: Mapping[str, Any],
    sequence: Mapping[str, Any],
    seconds_total: float,
    job: Mapping[str, Any] | None = None,
    predictions: Mapping[str, int] | None = None,
) -> dict[str, Any]:
    """Assemble the result document from the answers (one per person and frame) and the frames'
    evaluations against ground truth (None without ground truth); its summary is :func:`summary_of`.
    ``predictions`` are the temporal stage's prediction counts (made, kept, clipped into the joint
    limits, dropped as implausible or self-colliding), None for configurations without predictions."""
    by_frame: dict[int, list[PersonAnswer]] = {int(i): [] for i in indices}
    evaluated = {e.frame_index: e for e in evaluations or ()}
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
        e = evaluated.get(i)
        frames.append(
            {
                "index": i,
                "people": people,
                "truth": None
                if e is None
                else {"people": e.truth, "answered": e.answered, "missed": e.missed, "false_answers": e.false_answers},
            }
        )
    return {
        "version": RESULT_VERSION,
        "sequence": dict(sequence),
        "config": dict(config),
        "job": None if job is None else dict(job),
        "summary": summary_of(answers, evaluations, len(frames), seconds_total),
        "predictions": None if predictions is None else dict(predictions),
        "frames": frames,
    }


TABLE_SUMMARY_KEYS = ("frames", "seconds_per_triplet", "person_frames_truth", "answered", "missed", "false_answers")
TABLE_TIMING_KEYS = ("detect_task_seconds", "trajectory_seconds")


def table_input(result: Mapping[str, Any]) -> dict[str, Any]:
    """What :func:`services.bench.table.row_of` reads of a result document, in the same shape: the
    configuration's and sequence's names, the summary's counts and seconds, the job's id and stage timings,
    and each answered person's on-line and smoothed errors (frames without people left out). A finished
    job's is kept with it (:func:`services.jobs.status.table_inputs`), so that a benchmark's table is not
    rebuilt from every job's whole result on each request."""
    job = result.get("job") or {}
    timings = job.get("timings") or {}
    frames = []
    for frame in result["frames"]:
        people = [
            {
                "error_cm": p.get("error_cm"),
                "smoothed": None if p.get("smoothed") is None else {"error_cm": p["smoothed"].get("error_cm")},
            }
            for p in frame.get("people") or ()
        ]
        if people:
            frames.append({"people": people})
    return {
        "config": {"name": result["config"]["name"]},
        "sequence": {"name": result["sequence"]["name"]},
        "summary": {k: result["summary"].get(k) for k in TABLE_SUMMARY_KEYS},
        "job": {"id": job.get("id"), "timings": {k: timings.get(k) for k in TABLE_TIMING_KEYS}},
        "frames": frames,
    }


def result_content(doc: Mapping[str, Any]) -> dict[str, Any]:
    """A result document without what legitimately differs between runs of the same job (its timings, the ids of
    the job and the sequence): two runs that computed the same thing give equal contents."""
    summary = {k: v for k, v in doc["summary"].items() if k != "seconds_per_triplet"}
    frames = [{"index": f["index"], "people": [dict(p) for p in f["people"]]} for f in doc["frames"]]
    return {"summary": summary, "frames": frames, "config": dict(doc["config"])}
