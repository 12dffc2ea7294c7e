"""Errors against ground truth: matching estimated people to true people, Eq. 8 errors, summaries."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from services.pipeline.records import FrameEvaluation

MATCH_DISTANCE_M = 1.0
"""An answer whose root is farther than this from every true person's answers no one (metres)."""


def match_people(
    estimated: NDArray[np.float64], truth: NDArray[np.float64], max_distance: float = MATCH_DISTANCE_M
) -> list[tuple[int, int]]:
    """Pair estimated and true people by root position, one to one (the one matching rule of the project).

    A pair farther apart than ``max_distance`` is impossible. Among the allowed pairs the matching
    pairs as many people as it can, and among those matchings it takes the one of least total
    distance (Hungarian method). Gating before the assignment, not after, is what keeps a far pair
    from displacing a near one: an ungated assignment may prefer two pairs of which one is then
    dropped to two allowed pairs. Equally good matchings are told apart by the solver, which gives
    the same pairs for the same input.

    Parameters
    ----------
    estimated : (P, 3) float array, metres
    truth : (Q, 3) float array, metres
    max_distance : float, metres
        Farthest allowed pair (inclusive); ``inf`` allows every pair.

    Returns
    -------
    list of (estimated index, true index), sorted by estimated index

    Raises
    ------
    ValueError
        If a position is not finite or ``max_distance`` is negative or NaN.
    """
    est = np.asarray(estimated, dtype=np.float64).reshape(-1, 3)
    tru = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if not max_distance >= 0:
        raise ValueError(f"max_distance must be a non-negative distance in metres, got {max_distance}")
    if not (np.isfinite(est).all() and np.isfinite(tru).all()):
        raise ValueError("estimated and true positions must be finite")
    if len(est) == 0 or len(tru) == 0:
        return []
    dist = np.linalg.norm(est[:, None, :] - tru[None, :, :], axis=2)
    allowed = dist <= max_distance
    if not allowed.any():
        return []
    # an impossible pair costs more than all allowed pairs together, so one more allowed pair always
    # beats any saving in distance
    impossible = 2.0 * (math.fsum(dist[allowed].ravel()) + 1.0)
    rows, cols = linear_sum_assignment(np.where(allowed, dist, impossible))
    return sorted((int(r), int(c)) for r, c in zip(rows, cols, strict=True) if allowed[r, c])


def summarize(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    """Mean, standard deviation and count of the values that are not None (None, None, 0 if there are none)."""
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return None, None, 0
    return float(v.mean()), float(v.std()), int(v.size)


def error_statistics(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """Mean, standard deviation, median, 90th percentile and the fraction under 10 of the errors that
    are not None (cm), and their count; None where there are none."""
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "std": None, "median": None, "p90": None, "under_10": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "under_10": float(np.mean(v < 10.0)),
        "n": int(v.size),
    }


def miss_counts(evaluations: Sequence[FrameEvaluation]) -> dict[str, float | int | None]:
    """Totals over frames: ``person_frames_truth``, ``answered``, ``missed``, ``false_answers`` and the
    ``miss_rate`` (missed over true person-frames; None without any)."""
    truth = sum(e.truth for e in evaluations)
    answered = sum(e.answered for e in evaluations)
    return {
        "person_frames_truth": truth,
        "answered": answered,
        "missed": truth - answered,
        "false_answers": sum(e.false_answers for e in evaluations),
        "miss_rate": (truth - answered) / truth if truth else None,
    }
