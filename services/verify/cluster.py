"""Hypothesis clustering by the pose distance ``d_x`` of Eq. 8 (paper section 3.5)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

IntArray = NDArray[np.int64]


def leader_clusters(joints: ArrayLike, radius: float) -> tuple[IntArray, IntArray]:
    """Leader clustering in the given order: each hypothesis joins the first leader within ``radius``.

    Parameters
    ----------
    joints : (N, 8, 3) float array, metres
        The Eq. 8 locations of each hypothesis (root included), in priority order (best first).
    radius : float, metres
        A hypothesis whose ``d_x`` to an earlier leader is at most this joins it; else it leads.

    Returns
    -------
    labels : (N,) int array
        Cluster of each hypothesis (``0 .. L-1``, in order of the leaders).
    leaders : (L,) int array
        Index of each cluster's leader (its prototype); ``labels[leaders[c]] == c``.
    """
    J = np.asarray(joints, dtype=np.float64)
    if J.ndim != 3 or J.shape[1:] != (8, 3):
        raise ValueError(f"joints must be (N, 8, 3), got {J.shape}")
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius!r}")
    n = J.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    leaders: list[int] = []
    flat = J.reshape(n, 8, 3)
    for i in range(n):
        if leaders:
            d = np.linalg.norm(flat[leaders] - flat[i], axis=-1).mean(axis=-1)
            hit = np.flatnonzero(d <= radius)
            if hit.size:
                labels[i] = hit[0]
                continue
        labels[i] = len(leaders)
        leaders.append(i)
    return labels, np.asarray(leaders, dtype=np.int64)
