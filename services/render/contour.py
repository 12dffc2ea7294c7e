"""Contour pixels of a silhouette and the truncated chamfer sum: one definition of each.

Library building (exemplar templates), matching (templates against a view's edges) and verification
(a rendered hypothesis against a view's edges) all compare a silhouette's contour with a distance
image. They share the two definitions here, so that the three agree by construction.

Contour pixel
    A foreground pixel (nonzero) with a 4-neighbour in the background, the image border counting as
    background (:func:`is_contour`, compiled, for use inside other kernels; :func:`contour_mask` for
    a whole image).

Truncated chamfer sum
    ``sum_t min(DT(p + t), tau)`` over template points ``t`` placed at ``p``, a point outside the
    image counting ``tau`` (:func:`chamfer_sum`). Callers divide by the number of points. The sum
    stops early once it exceeds a bound; each caller chooses the bound (``None``: never), so every
    early exit of the matching and clustering code is this one rule.

Every compiled kernel here has a plain numpy reference (``*_reference``) that the tests compare
it with.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

BoolImage = NDArray[np.bool_]


@numba.njit(cache=True, nogil=True)
def is_contour(image: NDArray[np.generic], r: int, c: int) -> bool:
    """Whether pixel ``(r, c)`` of ``image`` (nonzero: foreground) is a contour pixel.

    Compiled, for use inside other kernels; a pixel outside the image is no contour pixel.
    """
    height, width = image.shape
    if not (0 <= r < height and 0 <= c < width) or image[r, c] == 0:
        return False
    return (
        r == 0
        or c == 0
        or r == height - 1
        or c == width - 1
        or image[r - 1, c] == 0
        or image[r + 1, c] == 0
        or image[r, c - 1] == 0
        or image[r, c + 1] == 0
    )


@numba.njit(cache=True, nogil=True)
def _contour_mask(image: NDArray[np.generic], out: NDArray[np.bool_]) -> None:
    height, width = image.shape
    for r in range(height):
        for c in range(width):
            out[r, c] = is_contour(image, r, c)


def contour_mask(mask: NDArray[np.generic]) -> BoolImage:
    """Contour pixels of a mask (any dtype, nonzero is foreground): ``(H, W)`` bool.

    Parameters
    ----------
    mask : (H, W) array
    """
    m = np.ascontiguousarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be a 2-D image, got shape {m.shape}")
    if m.dtype.kind not in "biuf":
        raise ValueError(f"mask must be a boolean or numeric image, got dtype {m.dtype}")
    out = np.zeros(m.shape, dtype=np.bool_)
    if m.size:
        _contour_mask(m, out)
    return out


def contour_mask_reference(mask: NDArray[np.generic]) -> BoolImage:
    """:func:`contour_mask` with numpy array shifts (for tests)."""
    m = np.asarray(mask) != 0
    padded = np.pad(m, 1, constant_values=False)
    interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    out: BoolImage = m & ~interior
    return out


@numba.njit(cache=True, nogil=True)
def chamfer_sum(
    dt: NDArray[np.generic],
    pts: NDArray[np.integer],
    a: int,
    b: int,
    stride: int,
    x0: int,
    y0: int,
    tau: float,
    budget: float | None,
) -> float:
    """Truncated chamfer sum of template points ``pts[a:b:stride]`` placed at ``(x0, y0)``.

    Each point ``(dx, dy)`` looks up ``dt[y0 + dy, x0 + dx]`` and adds it, or ``tau`` where it is
    not below ``tau`` or falls outside the image. Accumulates in float64, in point order.

    Parameters
    ----------
    dt : (H, W) array
        Distance image (pixels; any real dtype: float32 or the clustering's uint8 quanta).
    pts : (M, 2) int array
        Template points ``(dx, dy)``, pixels.
    a, b, stride : int
        The points used: ``a, a + stride, ... < b``; ``0 <= a <= b <= M``, ``stride >= 1`` (else
        the result is NaN and nothing is read).
    x0, y0 : int
        Where the template's reference point is placed ``(col, row)``.
    tau : float
        Truncation (``inf``: none).
    budget : float or None
        Early exit: the sum stops after the first point at which it exceeds ``budget`` and returns
        the running sum then. A result above ``budget`` therefore means "stopped, the full sum is at
        least this"; a result at or below it is the full sum. ``None``: no early exit (numba then
        compiles the loop without the test, which costs a fifth of the time per point; ``inf``
        gives the same sum).

    Returns
    -------
    float
        The (running) sum, pixels (or the distance image's unit).
    """
    # a guard, not the check: the public wrappers raise ValueError before (an exception here would
    # cost a third of the time per call in the clustering's inner loop)
    if a < 0 or b > pts.shape[0] or a > b or stride < 1:
        return np.nan
    height, width = dt.shape
    s = 0.0
    for i in range(a, b, stride):
        u = x0 + pts[i, 0]
        v = y0 + pts[i, 1]
        if 0 <= u < width and 0 <= v < height:
            d = dt[v, u]
            s += d if d < tau else tau
        else:
            s += tau
        if budget is not None and s > budget:
            break
    return s


def chamfer_sum_reference(
    dt: NDArray[np.generic],
    pts: NDArray[np.integer],
    a: int,
    b: int,
    stride: int,
    x0: int,
    y0: int,
    tau: float,
    budget: float | None,
) -> float:
    """:func:`chamfer_sum` with numpy (a sequential cumulative sum; for tests)."""
    if a < 0 or b > len(pts) or a > b or stride < 1:
        return float("nan")
    p = np.asarray(pts[a:b:stride], dtype=np.int64)
    if len(p) == 0:
        return 0.0
    height, width = dt.shape
    u, v = x0 + p[:, 0], y0 + p[:, 1]
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    d = np.full(len(p), float(tau))
    looked = np.asarray(dt[v[inside], u[inside]], dtype=np.float64)
    d[inside] = np.where(looked < tau, looked, tau)
    running = np.cumsum(d)
    over = np.flatnonzero(running > (np.inf if budget is None else budget))
    return float(running[over[0]] if over.size else running[-1])
