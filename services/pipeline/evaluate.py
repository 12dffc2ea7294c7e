"""Errors against ground truth: matching estimated people to true people, Eq. 8 errors, summaries."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment


def match_people(
    estimated: NDArray[np.float64], truth: NDArray[np.float64], max_distance: float = 1.0
) -> list[tuple[int, int]]:
    """Pair estimated and true people by root position (minimum total distance, Hungarian method).

    Parameters
    ----------
    estimated : (P, 3) float array, metres
    truth : (Q, 3) float array, metres
    max_distance : float, metres
        Pairs farther apart than this are not matched.

    Returns
    -------
    list of (estimated index, true index), sorted by estimated index
    """
    est = np.asarray(estimated, dtype=np.float64).reshape(-1, 3)
    tru = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if len(est) == 0 or len(tru) == 0:
        return []
    cost = np.linalg.norm(est[:, None, :] - tru[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    return sorted((int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] <= max_distance)


def summarize(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    """Mean, standard deviation and count of the values that are not None (None, None, 0 if there are none)."""
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return None, None, 0
    return float(v.mean()), float(v.std()), int(v.size)
