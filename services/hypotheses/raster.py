"""Fast orthographic silhouettes and contours for the library build (compiled with numba).

A silhouette needs no z-buffer: it is the union of the projected triangles. Each triangle is
filled row by row over the pixel centres it covers (the coverage rule of
:mod:`services.render.raster`: a pixel whose centre lies inside or on the triangle), so with the
same mesh the result equals :meth:`services.render.model.ModelRenderer.silhouettes_orthographic`
up to pixel centres lying exactly on an edge. :func:`fill_reference` is the same in plain Python.

Contours are the silhouette's contour pixels (:func:`services.render.contour.is_contour`: foreground
pixels with a 4-neighbour in the background, the image border counting as background), as in
:func:`services.render.model.silhouette_edges` and verification.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from services.body.model import DEFAULT_BODY, BodyMesh, BodyModel, as_poses, body_mesh, part_transforms
from services.geometry.camera import OrthographicCamera
from services.render.contour import is_contour

BoolArray = NDArray[np.bool_]

_EPS = 1e-9


def _fill(uv: NDArray[np.float64], faces: NDArray[np.int32], out: NDArray[np.bool_], cull: bool) -> None:
    """Fill triangles ``faces`` of vertices ``uv (V, 2)`` into the mask ``out (H, W)``.

    With ``cull``, triangles of negative signed area are skipped: the mesh is closed, so the
    triangles of either orientation alone cover the whole silhouette (tests check this).
    """
    height, width = out.shape
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        x0, y0 = uv[i0, 0], uv[i0, 1]
        x1, y1 = uv[i1, 0], uv[i1, 1]
        x2, y2 = uv[i2, 0], uv[i2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or (cull and area < 0.0):
            continue
        rmin = max(math.ceil(min(y0, y1, y2)), 0)
        rmax = min(math.floor(max(y0, y1, y2)), height - 1)
        if rmin > rmax:
            continue
        for r in range(rmin, rmax + 1):
            y = float(r)
            lo = math.inf
            hi = -math.inf
            # the covered x range of this row: where the row crosses the three edges
            for xa, ya, xb, yb in ((x0, y0, x1, y1), (x1, y1, x2, y2), (x2, y2, x0, y0)):
                if (ya <= y <= yb) or (yb <= y <= ya):
                    if ya == yb:
                        lo = min(lo, xa, xb)
                        hi = max(hi, xa, xb)
                    else:
                        x = xa + (y - ya) * (xb - xa) / (yb - ya)
                        lo = min(lo, x)
                        hi = max(hi, x)
            if lo > hi:
                continue
            c0 = max(math.ceil(lo - _EPS), 0)
            c1 = min(math.floor(hi + _EPS), width - 1)
            for c in range(c0, c1 + 1):
                out[r, c] = True


_fill_jit = numba.njit(cache=True, nogil=True)(_fill)


@numba.njit(cache=True, nogil=True)
def _fill_batch(uv: NDArray[np.float64], faces: NDArray[np.int32], out: NDArray[np.bool_], cull: bool) -> None:
    for n in range(uv.shape[0]):
        _fill_jit(uv[n], faces, out[n], cull)


def fill_triangles(
    uv: NDArray[np.float64], faces: NDArray[np.int32], width: int, height: int, cull: bool = False
) -> BoolArray:
    """The compiled triangle fill of one mesh: ``(height, width)`` bool.

    Raises ``ValueError`` unless ``uv`` is ``(V, 2)``, ``faces`` an ``(F, 3)`` integer array of
    vertex indices below ``V`` and the size positive.
    """
    uv_a = np.ascontiguousarray(uv, dtype=np.float64)
    f = np.asarray(faces)
    if uv_a.ndim != 2 or uv_a.shape[1] != 2:
        raise ValueError(f"uv must be (V, 2), got {uv_a.shape}")
    if f.dtype.kind not in "iu" or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must be an (F, 3) integer array, got {f.dtype} with shape {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= uv_a.shape[0]):
        raise ValueError(f"faces must index the {uv_a.shape[0]} vertices, got values {f.min()}..{f.max()}")
    if width < 1 or height < 1:
        raise ValueError(f"the image size must be positive, got {width}x{height}")
    out = np.zeros((1, height, width), dtype=bool)
    _fill_batch(uv_a[None], np.ascontiguousarray(f, dtype=np.int32), out, cull)
    return out[0]


def fill_reference(
    uv: NDArray[np.float64], faces: NDArray[np.int32], width: int, height: int, cull: bool = False
) -> BoolArray:
    """:func:`fill_triangles` in plain Python (slow; for tests)."""
    out = np.zeros((height, width), dtype=bool)
    _fill(np.ascontiguousarray(uv, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int32), out, cull)
    return out


@numba.njit(cache=True, nogil=True)
def _contours(masks: NDArray[np.bool_], cx: int, cy: int, ptr: NDArray[np.int64], pts: NDArray[np.int16]) -> int:
    """Boundary pixels of each mask as ``(col - cx, row - cy)``; returns the number written (-1: no room)."""
    n_img, height, width = masks.shape
    k = 0
    ptr[0] = 0
    for n in range(n_img):
        m = masks[n]
        for r in range(height):
            for c in range(width):
                if is_contour(m, r, c):
                    if k >= pts.shape[0]:
                        return -1
                    pts[k, 0] = c - cx
                    pts[k, 1] = r - cy
                    k += 1
        ptr[n + 1] = k
    return k


def contour_points(masks: BoolArray, cx: int, cy: int) -> tuple[NDArray[np.int64], NDArray[np.int16]]:
    """Contours of masks as point lists relative to a reference pixel.

    Parameters
    ----------
    masks : (N, H, W) bool array
    cx, cy : int
        Reference pixel (column, row); points are ``(col - cx, row - cy)``.

    Returns
    -------
    ptr : (N + 1,) int64 array
        Mask ``n`` has points ``pts[ptr[n]:ptr[n + 1]]``, in row-major order.
    pts : (ptr[-1], 2) int16 array
    """
    m = np.ascontiguousarray(masks, dtype=np.bool_)
    if m.ndim != 3:
        raise ValueError(f"masks must be (N, H, W), got {m.shape}")
    ptr = np.zeros(m.shape[0] + 1, dtype=np.int64)
    room = max(64, int(m.sum() // 2) + 4 * m.shape[0])
    while True:
        pts = np.empty((room, 2), dtype=np.int16)
        k = _contours(m, int(cx), int(cy), ptr, pts)
        if k >= 0:
            return ptr, pts[:k].copy()
        room *= 2


@dataclass(frozen=True)
class ExemplarView:
    """The orthographic frame exemplars are rendered in.

    The viewer is at azimuth 0 (on the +x axis, so a pose with ``torso_phi = 0`` faces it) and
    ``elevation`` above the horizon, the torso centre at the origin; ``pixels_per_metre`` pixels per
    metre, the torso centre at pixel ``(cx, cy)`` of a ``width`` x ``height`` image.
    """

    elevation: float
    pixels_per_metre: float
    width: int
    height: int
    cx: int
    cy: int

    @classmethod
    def for_scale(cls, elevation: float, pixels_per_metre: float) -> ExemplarView:
        """A frame large enough for every pose of the model: 1.0 m either side, 1.05 m up, 0.9 m down."""
        half = math.ceil(1.0 * pixels_per_metre)
        up = math.ceil(1.05 * pixels_per_metre)
        down = math.ceil(0.9 * pixels_per_metre)
        return cls(float(elevation), float(pixels_per_metre), 2 * half + 1, up + down + 1, half, up)

    @property
    def camera(self) -> OrthographicCamera:
        return OrthographicCamera.from_angles(
            0.0, self.elevation, self.pixels_per_metre, self.width, self.height, float(self.cx), float(self.cy)
        )


class SilhouetteRenderer:
    """Batch orthographic silhouettes of a body model in an :class:`ExemplarView`.

    Parameters
    ----------
    body : BodyModel
    n_eta, n_omega : int
        Mesh resolution per part; coarser than :class:`services.render.model.ModelRenderer`'s
        default is fine at exemplar sizes (tests bound the difference).
    """

    def __init__(self, body: BodyModel = DEFAULT_BODY, n_eta: int = 8, n_omega: int = 12) -> None:
        self.body = body
        self.mesh: BodyMesh = body_mesh(body, n_eta, n_omega)
        self._faces = np.ascontiguousarray(self.mesh.faces, dtype=np.int32)
        part = self.mesh.part
        if np.any(np.diff(part) < 0):
            raise RuntimeError("body_mesh must list vertices part by part")
        self._part_ranges = [
            (int(np.searchsorted(part, k)), int(np.searchsorted(part, k, side="right")))
            for k in range(int(part.max()) + 1)
        ]

    def project(self, view: ExemplarView, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixel positions ``(N, V, 2)`` of the posed mesh vertices (roots at the origin)."""
        P, _ = as_poses(poses)
        T = part_transforms(P, None, self.body)
        R2 = view.camera.R[:2] * view.pixels_per_metre
        M = np.einsum("ab,npbc->npac", R2, T[:, :, :3, :3])
        o = np.einsum("ab,npb->npa", R2, T[:, :, :3, 3])
        o[..., 0] += view.cx
        o[..., 1] += view.cy
        uv = np.empty((P.shape[0], self.mesh.local.shape[0], 2))
        for k, (a, b) in enumerate(self._part_ranges):
            uv[:, a:b] = np.matmul(M[:, k], self.mesh.local[a:b].T).transpose(0, 2, 1) + o[:, k, None, :]
        return uv

    def silhouettes(
        self, view: ExemplarView, poses: NDArray[np.float64], batch: int = 1024, cull: bool = True
    ) -> BoolArray:
        """Silhouettes ``(N, H, W)`` of poses ``(N, 13)`` (radians) in the view."""
        P, _ = as_poses(poses)
        out = np.zeros((P.shape[0], view.height, view.width), dtype=bool)
        for s in range(0, P.shape[0], batch):
            _fill_batch(self.project(view, P[s : s + batch]), self._faces, out[s : s + batch], cull)
        return out
