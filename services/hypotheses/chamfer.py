"""Chamfer distances between edge templates and distance-transformed images (compiled with numba).

The (directed, truncated) chamfer distance of a template ``T`` placed at ``p`` in an image with
edge set ``E`` is ``D_c = (1/|T|) sum_t min(DT_E(p + t), tau)``: the mean distance (pixels) from the
template's points to the nearest image edge, each capped at ``tau`` so that a few missing edges do
not dominate (Gavrila & Philomin 1999; the paper's section 3.4). Template points falling outside
the image count ``tau``.

Templates are point lists relative to their reference point (the torso centre), stored for many
templates at once in CSR form: template ``i`` is ``pts[ptr[i]:ptr[i + 1]]``, rows ``(dx, dy)``.
Positions are the reference point's ``(x, y) = (col, row)`` in the image.

The sum itself is :func:`services.render.contour.chamfer_sum`, the one compiled loop that matching,
clustering and verification share; each caller here only chooses its early exit. The public
functions check their index arguments (template ids, offsets, shapes, dtypes) and raise
``ValueError`` before calling numba, which does not bounds-check.

Every compiled kernel here has a plain numpy reference (``*_reference``) that the tests compare
it with.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from services.geometry.distance import distance_transform as exact_distance_transform
from services.render.contour import chamfer_sum

FloatImage = NDArray[np.float32]
IntArray = NDArray[np.int64]

DT_QUANT = 16.0
"""Sub-pixel steps per pixel of the uint8 distance images used when clustering."""


def distance_transform(edges: NDArray[np.bool_]) -> FloatImage:
    """Euclidean distance (pixels) from every pixel to the nearest edge pixel; ``(H, W)`` float32, exact
    (:func:`services.geometry.distance.distance_transform`).

    Without any edge pixel, every distance is the image diagonal.
    """
    return exact_distance_transform(edges)


def points_image(pts: NDArray[np.int16], cx: int, cy: int, width: int, height: int) -> NDArray[np.bool_]:
    """Draw template points ``(n, 2)`` relative to ``(cx, cy)`` into a ``(height, width)`` bool image."""
    img = np.zeros((height, width), dtype=bool)
    x = pts[:, 0].astype(np.int64) + cx
    y = pts[:, 1].astype(np.int64) + cy
    ok = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    img[y[ok], x[ok]] = True
    return img


@numba.njit(cache=True, nogil=True)
def _capped_dts(
    ptr: IntArray,
    pts: NDArray[np.int16],
    ids: IntArray,
    cx: int,
    cy: int,
    table: NDArray[np.uint8],
    out: NDArray[np.uint8],
) -> None:
    n, height, width = out.shape
    r = (table.shape[0] - 1) // 2
    cap = table.max()
    for k in range(n):
        img = out[k]
        img[:, :] = cap
        i = ids[k]
        for q in range(ptr[i], ptr[i + 1]):
            x = cx + pts[q, 0]
            y = cy + pts[q, 1]
            for dy in range(-r, r + 1):
                yy = y + dy
                if yy < 0 or yy >= height:
                    continue
                for dx in range(-r, r + 1):
                    xx = x + dx
                    if xx < 0 or xx >= width:
                        continue
                    d = table[dy + r, dx + r]
                    if d < img[yy, xx]:
                        img[yy, xx] = d


def quantised_dts(
    ptr: IntArray, pts: NDArray[np.int16], ids: IntArray, cx: int, cy: int, width: int, height: int, cap: float
) -> NDArray[np.uint8]:
    """Distance images of templates, capped at ``cap`` pixels and stored in 1/16 pixel: ``(n, H, W)`` uint8.

    The exact Euclidean distance to the nearest template point, computed by stamping a disc of
    radius ``cap`` around every point (compiled); :func:`quantised_dts_reference` does the same
    with OpenCV's exact distance transform.
    """
    if not 0 < cap * DT_QUANT <= 255:
        raise ValueError(f"cap must be in (0, {255 / DT_QUANT:g}] pixels, got {cap}")
    r = int(np.ceil(cap))
    g = np.arange(-r, r + 1, dtype=np.float64)
    table = np.rint(np.minimum(np.hypot(g[None, :], g[:, None]), cap) * DT_QUANT).astype(np.uint8)
    if width < 1 or height < 1:
        raise ValueError(f"the image size must be positive, got {width}x{height}")
    p, q = check_templates(ptr, pts)
    t = check_template_ids(ids, p, len(q), "ids")
    out = np.empty((len(t), height, width), dtype=np.uint8)
    _capped_dts(p, q, t, int(cx), int(cy), table, out)
    return out


def quantised_dts_reference(
    ptr: IntArray, pts: NDArray[np.int16], ids: IntArray, cx: int, cy: int, width: int, height: int, cap: float
) -> NDArray[np.uint8]:
    """:func:`quantised_dts` through :func:`distance_transform` (for tests)."""
    out = np.empty((len(ids), height, width), dtype=np.uint8)
    for k, i in enumerate(np.asarray(ids, dtype=np.int64)):
        dt = distance_transform(points_image(pts[ptr[i] : ptr[i + 1]], cx, cy, width, height))
        out[k] = np.rint(np.minimum(dt, cap) * DT_QUANT).astype(np.uint8)
    return out


# -- checks at the public entries (numba does not bounds-check) ------------------------------------------
def _int_array(x: object, name: str, ndim: int = 1) -> IntArray:
    a = np.asarray(x)
    if a.dtype.kind not in "iu" or a.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D integer array, got {a.dtype} with shape {a.shape}")
    return np.ascontiguousarray(a, dtype=np.int64)


def check_templates(ptr: object, pts: object) -> tuple[IntArray, NDArray[np.int16]]:
    """CSR templates as the kernels take them: ``ptr (N + 1,)`` int64 and ``pts (M, 2)`` int16.

    Raises ``ValueError`` when ``ptr`` is no 1-D integer array of at least one offset or ``pts`` no
    ``(M, 2)`` integer array (of values that fit int16). Which offsets are valid is checked where
    templates are used (:func:`check_template_ids`).
    """
    p = _int_array(ptr, "ptr (template offsets)")
    if p.size < 1:
        raise ValueError("ptr (template offsets) must hold N + 1 offsets, got an empty array")
    q = np.asarray(pts)
    if q.dtype.kind not in "iu" or q.ndim != 2 or q.shape[1] != 2:
        raise ValueError(f"pts (template points) must be an (M, 2) integer array, got {q.dtype} with shape {q.shape}")
    if q.dtype != np.int16 and q.size and (q.min() < -32768 or q.max() > 32767):
        raise ValueError("pts (template points) must fit int16 (pixel offsets within +-32767)")
    return p, np.ascontiguousarray(q, dtype=np.int16)


def check_template_ids(ids: object, ptr: IntArray, n_points: int, name: str = "tpl") -> IntArray:
    """Template ids as int64, each naming a template of ``ptr`` whose points lie in ``0..n_points``.

    Raises ``ValueError`` for ids outside ``0..N-1`` or offsets that are decreasing or outside the points.
    """
    t = _int_array(ids, name)
    n = len(ptr) - 1
    if t.size:
        if t.min() < 0 or t.max() >= n:
            raise ValueError(f"{name} must name templates 0..{n - 1}, got values {t.min()}..{t.max()}")
        lo, hi = ptr[t], ptr[t + 1]
        if lo.min() < 0 or hi.max() > n_points or np.any(hi < lo):
            raise ValueError(f"ptr must hold non-decreasing offsets into the {n_points} template points")
    return t


def _image(a: object, name: str) -> FloatImage:
    img = np.asarray(a)
    if img.ndim != 2 or img.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a 2-D numeric image, got {img.dtype} with shape {img.shape}")
    return np.ascontiguousarray(img, dtype=np.float32)


def _dt_stack(dts: object, n: int, name: str = "dts") -> NDArray[np.uint8]:
    d = np.asarray(dts)
    if d.dtype != np.uint8 or d.ndim != 3:
        raise ValueError(f"{name} must be (N, H, W) uint8 distance images, got {d.dtype} with shape {d.shape}")
    if d.shape[0] < n:
        raise ValueError(f"{name} holds {d.shape[0]} distance images, {n} are needed")
    return np.ascontiguousarray(d)


# -- template-at-position scores -----------------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def template_distance(
    dt: NDArray[np.float32],
    ptr: IntArray,
    pts: NDArray[np.int16],
    t: int,
    x0: int,
    y0: int,
    tau: float,
    limit: float,
    stride: int = 1,
) -> float:
    """Chamfer distance (pixels) of template ``t`` at ``(x0, y0)``; ``inf`` once certainly above ``limit``.

    The mean of :func:`services.render.contour.chamfer_sum` over the template's points (every
    ``stride``-th with ``stride`` > 1), ``tau`` for an empty template; the sum stops as soon as it
    passes ``limit`` times the number of points (``limit = inf``: exact). Compiled, for use inside
    kernels whose public wrappers check the template ids (:func:`check_template_ids`); an id
    outside ``ptr`` gives NaN (a guard: nothing is read).
    """
    if t < 0 or t + 1 >= ptr.shape[0]:
        return np.nan
    a, b = ptr[t], ptr[t + 1]
    n = (b - a + stride - 1) // stride
    if n <= 0:
        return tau
    budget = limit * n
    s = chamfer_sum(dt, pts, a, b, stride, x0, y0, tau, budget)
    if s > budget:
        return np.inf
    return s / n


@numba.njit(cache=True, nogil=True)
def _score_pairs(
    dt: NDArray[np.float32],
    ptr: IntArray,
    pts: NDArray[np.int16],
    tpl: IntArray,
    xs: IntArray,
    ys: IntArray,
    tau: float,
    limit: float,
    out: NDArray[np.float64],
) -> None:
    for k in range(tpl.shape[0]):
        out[k] = template_distance(dt, ptr, pts, tpl[k], xs[k], ys[k], tau, limit, 1)


def score_pairs(
    dt: FloatImage,
    ptr: IntArray,
    pts: NDArray[np.int16],
    tpl: IntArray,
    xs: IntArray,
    ys: IntArray,
    tau: float,
    limit: float = np.inf,
) -> NDArray[np.float64]:
    """Chamfer distance of template ``tpl[k]`` at position ``(xs[k], ys[k])``, for every ``k``.

    Parameters
    ----------
    dt : (H, W) float32 array
        Distance transform of the image's edges (pixels).
    ptr, pts : CSR templates (see the module docstring)
    tpl, xs, ys : (K,) int arrays
    tau : float
        Truncation (pixels).
    limit : float
        Early termination: a pair whose distance certainly exceeds ``limit`` gets ``inf`` (its partial
        sum already passed ``limit * |T|``); pairs at or below ``limit`` are exact.

    Returns
    -------
    (K,) float64 array, pixels

    Raises
    ------
    ValueError
        When an array has the wrong shape or dtype or ``tpl`` names a template that does not exist.
    """
    image = _image(dt, "dt")
    p, q = check_templates(ptr, pts)
    t = check_template_ids(tpl, p, len(q))
    x, y = _int_array(xs, "xs"), _int_array(ys, "ys")
    if x.shape != t.shape or y.shape != t.shape:
        raise ValueError(f"tpl, xs and ys must have the same length, got {t.shape}, {x.shape} and {y.shape}")
    out = np.empty(len(t), dtype=np.float64)
    _score_pairs(image, p, q, t, x, y, float(tau), float(limit), out)
    return out


def score_pairs_reference(
    dt: FloatImage,
    ptr: IntArray,
    pts: NDArray[np.int16],
    tpl: IntArray,
    xs: IntArray,
    ys: IntArray,
    tau: float,
) -> NDArray[np.float64]:
    """:func:`score_pairs` (without early termination) in plain numpy."""
    height, width = dt.shape
    out = np.empty(len(tpl))
    for k, t in enumerate(tpl):
        p = pts[ptr[t] : ptr[t + 1]].astype(np.int64)
        if len(p) == 0:
            out[k] = tau
            continue
        u, v = xs[k] + p[:, 0], ys[k] + p[:, 1]
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        d = np.full(len(p), float(tau))
        d[inside] = np.minimum(dt[v[inside], u[inside]], tau)
        out[k] = d.mean()
    return out


@numba.njit(cache=True, nogil=True)
def _score_window(
    dt: NDArray[np.float32],
    ptr: IntArray,
    pts: NDArray[np.int16],
    tpl: IntArray,
    x0: int,
    x1: int,
    y0: int,
    y1: int,
    tau: float,
    best: NDArray[np.float64],
    best_x: IntArray,
    best_y: IntArray,
) -> None:
    for k in range(tpl.shape[0]):
        t = tpl[k]
        a, b = ptr[t], ptr[t + 1]
        n = b - a
        bs = np.inf
        bx = x0
        by = y0
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                if n > 0:
                    # a position whose running sum reaches the best so far cannot beat it: stop there
                    # (the bound just below bs * n makes the sum's "exceeds" mean "reaches")
                    m = chamfer_sum(dt, pts, a, b, 1, x, y, tau, np.nextafter(bs * n, -np.inf)) / n
                else:
                    m = tau
                if m < bs:
                    bs = m
                    bx = x
                    by = y
        best[k] = bs
        best_x[k] = bx
        best_y[k] = by


def best_in_window(
    dt: FloatImage,
    ptr: IntArray,
    pts: NDArray[np.int16],
    tpl: IntArray,
    window: tuple[int, int, int, int],
    tau: float,
) -> tuple[NDArray[np.float64], IntArray, IntArray]:
    """Brute force: each template's best distance over every position of a window, step one pixel.

    Parameters
    ----------
    window : (x0, x1, y0, y1)
        Inclusive position range.

    Returns
    -------
    best : (K,) float64, pixels
    x, y : (K,) int64 arrays
        The best position (the first in row-major order among equals).
    """
    x0, x1, y0, y1 = (int(v) for v in window)
    image = _image(dt, "dt")
    p, q = check_templates(ptr, pts)
    t = check_template_ids(tpl, p, len(q))
    k = len(t)
    best = np.empty(k)
    bx = np.empty(k, dtype=np.int64)
    by = np.empty(k, dtype=np.int64)
    _score_window(image, p, q, t, x0, x1, y0, y1, float(tau), best, bx, by)
    return best, bx, by


# -- template-to-template distances (clustering) --------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def _directed_q(dtq: NDArray[np.uint8], pts: NDArray[np.int16], a: int, b: int, cx: int, cy: int) -> float:
    # the distance images hold 1/16 pixel, capped at 255 (a point outside counts the cap)
    return chamfer_sum(dtq, pts, a, b, 1, cx, cy, 255.0, None) / max(b - a, 1) / DT_QUANT


@numba.njit(cache=True, nogil=True)
def _symmetric_q(
    dts: NDArray[np.uint8], ptr: IntArray, pts: NDArray[np.int16], i: int, j: int, di: int, dj: int, cx: int, cy: int
) -> float:
    d1 = _directed_q(dts[dj], pts, ptr[i], ptr[i + 1], cx, cy)
    d2 = _directed_q(dts[di], pts, ptr[j], ptr[j + 1], cx, cy)
    return max(d1, d2)


def symmetric_q(
    dts: NDArray[np.uint8], ptr: IntArray, pts: NDArray[np.int16], i: int, j: int, di: int, dj: int, cx: int, cy: int
) -> float:
    """Symmetric chamfer ``max(d(i->j), d(j->i))`` (pixels) of templates ``i`` and ``j`` at the same alignment.

    ``dts[di]`` and ``dts[dj]`` are their quantised distance images (:func:`quantised_dts`).
    """
    p, q = check_templates(ptr, pts)
    check_template_ids([i, j], p, len(q), "i, j")
    d = _dt_stack(dts, 0)
    if not (0 <= di < len(d) and 0 <= dj < len(d)):
        raise ValueError(f"di and dj must index the {len(d)} distance images, got {di} and {dj}")
    return float(_symmetric_q(d, p, q, int(i), int(j), int(di), int(dj), int(cx), int(cy)))


def symmetric_reference(
    ptr: IntArray, pts: NDArray[np.int16], i: int, j: int, cx: int, cy: int, width: int, height: int, cap: float
) -> float:
    """Symmetric capped chamfer of two templates, exactly (float distance images; for tests)."""

    def directed(src: int, dst: int) -> float:
        dt = np.minimum(distance_transform(points_image(pts[ptr[dst] : ptr[dst + 1]], cx, cy, width, height)), cap)
        p = pts[ptr[src] : ptr[src + 1]].astype(np.int64)
        u, v = p[:, 0] + cx, p[:, 1] + cy
        ok = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        d = np.full(len(p), 255.0 / DT_QUANT)
        d[ok] = dt[v[ok], u[ok]]
        return float(d.mean())

    return max(directed(i, j), directed(j, i))


def leader_clusters_bounded(
    order: IntArray,
    knn: IntArray,
    dts: NDArray[np.uint8],
    ptr: IntArray,
    pts: NDArray[np.int16],
    cx: int,
    cy: int,
    tau: float,
    radius: NDArray[np.float64],
    max_radius: float,
) -> tuple[IntArray, NDArray[np.float64]]:
    """Greedy leader clustering under the symmetric chamfer distance, with a bound on the chain of hops.

    Items are visited in ``order``; an unclaimed item leads, and claims those of its ``knn``
    neighbours that are still unclaimed and within the bounds below.

    Item ``i`` stands for members at most ``radius[i]`` pixels of hops away (0 for a single
    silhouette). An unclaimed neighbour ``j`` joins a leader ``i`` when ``d(i, j) <= tau`` and
    ``d(i, j) + radius[j] <= max_radius``; the leader's radius becomes the largest such sum (or
    its own). The chamfer distance is no metric, so the radius bounds the sum of the hops from a
    member to its leader, not their distance. Single silhouettes (``radius`` 0) with
    ``max_radius >= tau`` give plain leader clustering: ``d(i, j) <= tau`` alone decides.

    Parameters
    ----------
    order : (N,) int array
        A permutation of the items.
    knn : (N, k) int array
        Candidate neighbours of each item (``-1`` for none); the item itself may be among them.
    dts : (N, H, W) uint8
        Quantised distance images of the items (:func:`quantised_dts`), in item order.
    tau : float, pixels
    radius : (N,) float array, pixels
    max_radius : float, pixels

    Returns
    -------
    leader : (N,) int64 array
        The leader of each item (leaders lead themselves).
    radius : (N,) float64 array
        The new radius of each leader (other items keep theirs).

    Raises
    ------
    ValueError
        When ``order`` is no permutation, ``knn`` names items that do not exist, or ``dts``,
        ``ptr`` or ``radius`` do not hold one entry per item.
    """
    o = _int_array(order, "order")
    n = len(o)
    if not np.array_equal(np.sort(o), np.arange(n)):
        raise ValueError(f"order must be a permutation of 0..{n - 1}")
    k = _int_array(knn, "knn", ndim=2)
    if k.shape[0] != n or (k.size and (k.min() < -1 or k.max() >= n)):
        raise ValueError(f"knn must be ({n}, k) with values in -1..{n - 1}, got shape {k.shape}")
    p, q = check_templates(ptr, pts)
    check_template_ids(np.arange(n), p, len(q), "items")
    d = _dt_stack(dts, n)
    r = np.ascontiguousarray(radius, dtype=np.float64)
    if r.shape != (n,):
        raise ValueError(f"radius must be ({n},), got {r.shape}")
    return _leader_clusters_bounded(o, k, d, p, q, int(cx), int(cy), float(tau), r, float(max_radius))


@numba.njit(cache=True, nogil=True)
def _leader_clusters_bounded(
    order: IntArray,
    knn: IntArray,
    dts: NDArray[np.uint8],
    ptr: IntArray,
    pts: NDArray[np.int16],
    cx: int,
    cy: int,
    tau: float,
    radius: NDArray[np.float64],
    max_radius: float,
) -> tuple[IntArray, NDArray[np.float64]]:
    n = order.shape[0]
    leader = np.full(n, -1, dtype=np.int64)
    out = radius.copy()
    for oi in range(n):
        i = order[oi]
        if leader[i] >= 0:
            continue
        leader[i] = i
        for kk in range(knn.shape[1]):
            j = knn[i, kk]
            if j < 0 or leader[j] >= 0:
                continue
            d = _symmetric_q(dts, ptr, pts, i, j, i, j, cx, cy)
            if d <= tau and d + radius[j] <= max_radius:
                leader[j] = i
                if d + radius[j] > out[i]:
                    out[i] = d + radius[j]
    return leader, out


def leader_clusters_bounded_reference(
    order: IntArray,
    knn: IntArray,
    dts: NDArray[np.uint8],
    ptr: IntArray,
    pts: NDArray[np.int16],
    cx: int,
    cy: int,
    tau: float,
    radius: NDArray[np.float64],
    max_radius: float,
) -> tuple[IntArray, NDArray[np.float64]]:
    """:func:`leader_clusters_bounded` in plain Python (for tests)."""

    def directed(dtq: NDArray[np.uint8], src: int) -> float:
        p = pts[ptr[src] : ptr[src + 1]].astype(np.int64)
        u, v = p[:, 0] + cx, p[:, 1] + cy
        h, w = dtq.shape
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.full(len(p), 255.0)
        d[ok] = dtq[v[ok], u[ok]]
        return float(d.sum() / max(len(p), 1) / DT_QUANT)

    leader = np.full(len(order), -1, dtype=np.int64)
    out = np.array(radius, dtype=np.float64)
    for i in order:
        if leader[i] >= 0:
            continue
        leader[i] = i
        for j in knn[i]:
            if j < 0 or leader[j] >= 0:
                continue
            d = max(directed(dts[j], i), directed(dts[i], j))
            if d <= tau and d + radius[j] <= max_radius:
                leader[j] = i
                out[i] = max(out[i], d + radius[j])
    return leader, out


@numba.njit(cache=True, nogil=True)
def _pairwise_q(
    dts: NDArray[np.uint8], ptr: IntArray, pts: NDArray[np.int16], ids: IntArray, cx: int, cy: int
) -> NDArray[np.float64]:
    m = ids.shape[0]
    out = np.zeros((m, m))
    for a in range(m):
        for b in range(a + 1, m):
            d = _symmetric_q(dts, ptr, pts, ids[a], ids[b], a, b, cx, cy)
            out[a, b] = d
            out[b, a] = d
    return out


def pairwise_q(
    dts: NDArray[np.uint8], ptr: IntArray, pts: NDArray[np.int16], ids: IntArray, cx: int, cy: int
) -> NDArray[np.float64]:
    """Symmetric chamfer between all pairs of templates ``ids`` (``dts`` in the order of ``ids``): ``(m, m)``."""
    p, q = check_templates(ptr, pts)
    t = check_template_ids(ids, p, len(q), "ids")
    out: NDArray[np.float64] = _pairwise_q(_dt_stack(dts, len(t)), p, q, t, int(cx), int(cy))
    return out


@numba.njit(cache=True, nogil=True)
def _row_q(
    dts: NDArray[np.uint8], ptr: IntArray, pts: NDArray[np.int16], ids: IntArray, a: int, cx: int, cy: int
) -> NDArray[np.float64]:
    m = ids.shape[0]
    out = np.zeros(m)
    for b in range(m):
        if b != a:
            out[b] = _symmetric_q(dts, ptr, pts, ids[a], ids[b], a, b, cx, cy)
    return out


def row_q(
    dts: NDArray[np.uint8], ptr: IntArray, pts: NDArray[np.int16], ids: IntArray, a: int, cx: int, cy: int
) -> NDArray[np.float64]:
    """Symmetric chamfer from template ``ids[a]`` to every template of ``ids`` (``dts`` in the order of ``ids``)."""
    p, q = check_templates(ptr, pts)
    t = check_template_ids(ids, p, len(q), "ids")
    if not 0 <= a < len(t):
        raise ValueError(f"a must index ids (0..{len(t) - 1}), got {a}")
    out: NDArray[np.float64] = _row_q(_dt_stack(dts, len(t)), p, q, t, int(a), int(cx), int(cy))
    return out
