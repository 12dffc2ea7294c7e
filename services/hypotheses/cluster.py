"""Clustering of silhouette templates: exemplars (leader clustering) and the template tree's levels.

The chamfer distance itself decides membership (:func:`services.hypotheses.chamfer.leader_clusters_bounded`);
a cheap descriptor only proposes candidates: the capped distance image of a template, averaged
over ``block`` x ``block`` pixel blocks and reduced by PCA. Templates with a small chamfer
distance have similar distance images, so their descriptors are near; a pair the descriptor
misses is merely kept apart (the library gets a little larger, never wrong).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from services.hypotheses.chamfer import DT_QUANT, pairwise_q, row_q

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def block_descriptors(dtq: NDArray[np.uint8], block: int = 4) -> NDArray[np.float32]:
    """Block means of quantised distance images: ``(N, ceil(H/block) * ceil(W/block))`` float32, pixels.

    Partial blocks at the right and bottom are padded with the cap (the largest value).
    """
    n, h, w = dtq.shape
    hb, wb = -(-h // block), -(-w // block)
    pad = np.full((n, hb * block, wb * block), int(dtq.max()) if dtq.size else 0, dtype=np.uint8)
    pad[:, :h, :w] = dtq
    sums = pad.reshape(n, hb, block, wb, block).sum(axis=(2, 4), dtype=np.uint32)
    out = sums.reshape(n, -1).astype(np.float32) * np.float32(1.0 / (block * block * DT_QUANT))
    return out


def pca(X: NDArray[np.float32], dims: int, seed: int, sample: int = 20000) -> tuple[FloatArray, FloatArray]:
    """Mean ``(D,)`` and the first ``dims`` principal axes ``(dims, D)`` of the rows of ``X``.

    Fitted on at most ``sample`` rows chosen with ``seed``; the axes' signs are fixed (largest
    component positive) so that the result is reproducible.
    """
    rng = np.random.default_rng(seed)
    rows = X if len(X) <= sample else X[np.sort(rng.choice(len(X), sample, replace=False))]
    rows64 = np.asarray(rows, dtype=np.float64)
    mean = rows64.mean(axis=0)
    centred = rows64 - mean
    # eigenvectors of the covariance: cheaper than an SVD of the rows and the same axes
    w, v = np.linalg.eigh(centred.T @ centred)
    axes = v[:, np.argsort(w)[::-1][: min(dims, v.shape[1])]].T
    sign = np.sign(axes[np.arange(len(axes)), np.abs(axes).argmax(axis=1)])
    sign[sign == 0] = 1.0
    return mean, axes * sign[:, None]


def project(X: NDArray[np.float32], mean: FloatArray, axes: FloatArray) -> NDArray[np.float32]:
    """PCA coordinates ``(N, dims)`` float32."""
    return np.ascontiguousarray((X - mean) @ axes.T, dtype=np.float32)


def nearest_neighbours(Y: NDArray[np.float32], k: int) -> IntArray:
    """The ``k`` nearest rows of each row (itself included), ``(N, k)`` int64, ``-1`` padded."""
    n = len(Y)
    if n == 0:
        return np.zeros((0, k), dtype=np.int64)
    kk = min(k, n)
    _, idx = cKDTree(Y).query(Y, k=kk)
    idx = np.asarray(idx, dtype=np.int64).reshape(n, kk)
    if kk < k:
        idx = np.hstack([idx, np.full((n, k - kk), -1, dtype=np.int64)])
    return idx


def kmeans(Y: NDArray[np.float32], k: int, seed: int, iterations: int = 10) -> IntArray:
    """Lloyd's k-means; returns labels ``(N,)`` in ``0..k'-1`` (empty clusters dropped, renumbered).

    Initial centres are ``k`` distinct rows drawn with ``seed``.
    """
    n = len(Y)
    if k >= n:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    X = Y.astype(np.float32)
    C = X[np.sort(rng.choice(n, k, replace=False))].copy()
    labels = np.zeros(n, dtype=np.int64)
    x2 = (X * X).sum(axis=1)
    for _ in range(iterations):
        c2 = (C * C).sum(axis=1)
        for s in range(0, n, 8192):
            d = x2[s : s + 8192, None] - 2.0 * (X[s : s + 8192] @ C.T) + c2[None, :]
            labels[s : s + 8192] = d.argmin(axis=1)
        counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(C)
        np.add.at(sums, labels, X)
        nonempty = counts > 0
        C[nonempty] = sums[nonempty] / counts[nonempty, None]
    _, out = np.unique(labels, return_inverse=True)
    return out.astype(np.int64)


def medoid(
    dts: NDArray[np.uint8],
    ptr: IntArray,
    pts: NDArray[np.int16],
    ids: IntArray,
    cx: int,
    cy: int,
    max_candidates: int = 48,
) -> tuple[int, float]:
    """The member whose largest symmetric chamfer distance to the others is smallest.

    With more than ``max_candidates`` members, the candidates are an evenly spaced subset of them
    (every member still counts in the maximum).

    Returns
    -------
    index : int
        Position of the medoid within ``ids``.
    radius : float, pixels
        Its largest distance to a member.
    """
    m = len(ids)
    if m == 1:
        return 0, 0.0
    if m <= max_candidates:
        D = pairwise_q(dts, ptr, pts, ids, cx, cy)
        worst = D.max(axis=1)
        best = int(np.argmin(worst))
        return best, float(worst[best])
    cand = np.unique(np.linspace(0, m - 1, max_candidates).round().astype(np.int64))
    best, best_r = 0, np.inf
    for c in cand:
        r = float(row_q(dts, ptr, pts, ids, int(c), cx, cy).max())
        if r < best_r:
            best, best_r = int(c), r
    return best, best_r
