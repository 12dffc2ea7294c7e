"""A small z-buffered triangle rasteriser for label masks (compiled with numba).

Pixel ``(row, col)`` is covered by a triangle when its centre ``(u, v) = (col, row)`` lies inside
or on the triangle's edges. Depth is interpolated perspective-correctly (linear in ``1/z``) for
perspective views; for orthographic views pass ``perspective=False`` and depth is linear.
:func:`rasterize_reference` is the same algorithm in plain Python, kept for tests.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


def _rasterize(
    uv: NDArray[np.float64],
    depth: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_label: NDArray[np.integer],
    labels: NDArray[np.integer],
    zbuf: NDArray[np.float32],
    perspective: bool,
    near: float,
) -> None:
    height, width = labels.shape
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        z0, z1, z2 = depth[i0], depth[i1], depth[i2]
        if perspective and (z0 <= near or z1 <= near or z2 <= near):
            continue
        x0, y0 = uv[i0, 0], uv[i0, 1]
        x1, y1 = uv[i1, 0], uv[i1, 1]
        x2, y2 = uv[i2, 0], uv[i2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        cmin = max(int(np.ceil(min(x0, x1, x2))), 0)
        cmax = min(int(np.floor(max(x0, x1, x2))), width - 1)
        rmin = max(int(np.ceil(min(y0, y1, y2))), 0)
        rmax = min(int(np.floor(max(y0, y1, y2))), height - 1)
        if cmin > cmax or rmin > rmax:
            continue
        inv_area = 1.0 / area
        if perspective:
            q0, q1, q2 = 1.0 / z0, 1.0 / z1, 1.0 / z2
        else:
            q0, q1, q2 = z0, z1, z2
        lab = face_label[f]
        for r in range(rmin, rmax + 1):
            py = float(r)
            for c in range(cmin, cmax + 1):
                px = float(c)
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) * inv_area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) * inv_area
                w2 = 1.0 - w0 - w1
                if w0 < -1e-9 or w1 < -1e-9 or w2 < -1e-9:
                    continue
                q = w0 * q0 + w1 * q1 + w2 * q2
                z = 1.0 / q if perspective else q
                if z < zbuf[r, c]:
                    zbuf[r, c] = z
                    labels[r, c] = lab


_rasterize_jit = numba.njit(cache=True, nogil=True)(_rasterize)


def _prepare(
    uv: NDArray[np.float64],
    depth: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_label: NDArray[np.integer],
    width: int,
    height: int,
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.int32],
    NDArray[np.uint8],
    NDArray[np.uint8],
    NDArray[np.float32],
]:
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    depth = np.ascontiguousarray(depth, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    lab = np.ascontiguousarray(face_label, dtype=np.uint8)
    if uv.ndim != 2 or uv.shape[1] != 2 or depth.shape != (uv.shape[0],):
        raise ValueError(f"uv must be (V, 2) and depth (V,), got {uv.shape} and {depth.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or lab.shape != (faces.shape[0],):
        raise ValueError(f"faces must be (F, 3) and face_label (F,), got {faces.shape} and {lab.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= uv.shape[0]):
        raise ValueError("faces index vertices that do not exist")
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    labels = np.zeros((height, width), dtype=np.uint8)
    zbuf = np.full((height, width), np.inf, dtype=np.float32)
    return uv, depth, faces, lab, labels, zbuf


def rasterize(
    uv: NDArray[np.float64],
    depth: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_label: NDArray[np.integer],
    width: int,
    height: int,
    perspective: bool = True,
    near: float = 1e-3,
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Rasterise labelled triangles with a z-buffer.

    Parameters
    ----------
    uv : (V, 2) float array
        Vertex positions in pixels ``(u, v)``.
    depth : (V,) float array
        Vertex depth (metres along the viewing direction).
    faces : (F, 3) int array
        Triangles as vertex indices.
    face_label : (F,) int array
        Label written for each triangle, 1..255 (0 is background).
    width, height : int
        Image size.
    perspective : bool
        Interpolate ``1/z`` (perspective) or ``z`` (orthographic); triangles with a vertex nearer
        than ``near`` are dropped in perspective mode.

    Returns
    -------
    labels : (height, width) uint8 array
    depth : (height, width) float32 array, ``inf`` where nothing was drawn
    """
    uv, depth, faces, lab, labels, zbuf = _prepare(uv, depth, faces, face_label, width, height)
    _rasterize_jit(uv, depth, faces, lab, labels, zbuf, perspective, near)
    return labels, zbuf


def rasterize_faces(
    uv: NDArray[np.float64],
    depth: NDArray[np.float64],
    faces: NDArray[np.int32],
    width: int,
    height: int,
    perspective: bool = True,
    near: float = 1e-3,
) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
    """:func:`rasterize` writing each pixel's nearest triangle index instead of a label.

    Returns
    -------
    face : (height, width) int32 array
        Index into ``faces`` of the nearest triangle, -1 where nothing was drawn.
    depth : (height, width) float32 array, ``inf`` where nothing was drawn
    """
    uv, depth, faces, _, _, zbuf = _prepare(uv, depth, faces, np.ones(len(faces), np.uint8), width, height)
    ids = np.full((height, width), -1, dtype=np.int32)
    _rasterize_jit(uv, depth, faces, np.arange(len(faces), dtype=np.int32), ids, zbuf, perspective, near)
    return ids, zbuf


def rasterize_reference(
    uv: NDArray[np.float64],
    depth: NDArray[np.float64],
    faces: NDArray[np.int32],
    face_label: NDArray[np.integer],
    width: int,
    height: int,
    perspective: bool = True,
    near: float = 1e-3,
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """:func:`rasterize` in plain Python (slow; for tests)."""
    uv, depth, faces, lab, labels, zbuf = _prepare(uv, depth, faces, face_label, width, height)
    _rasterize(uv, depth, faces, lab, labels, zbuf, perspective, near)
    return labels, zbuf
