"""What verification measures: the shape distance (Eq. 6) and the texture distance (Eq. 7).

For each person and camera an :class:`ViewObservation` holds a window around the region of
interest (widened by ``VerifyConfig.window_pad``), the distance transform of the pre-processing's
Canny edges there (image pixels, truncated), the matching scale and, for texture, the window of the
image in normalised RGB (``r = R / L`` with ``L`` the image's mean ``R + G + B``, section 3.7).

A hypothesis is rendered into each window (:func:`services.render.raster.rasterize`, the same
z-buffer as every other rendering of the model); its silhouette contour pixels look up the distance
transform. ``D_c`` is their mean, converted to pixels at the pre-processing scale (``x scale``) so
that near and far cameras weigh alike, per camera and per part group (contour pixels labelled by the
part they belong to). The texture distance of a camera is the mean, over the model pixels whose
triangle has a texture, of the Euclidean distance between the texture's and the image's
normalised colours (truncated at ``VerifyConfig.texture_cap``).

Every observation measures every hypothesis, so that hypotheses are compared over the same views:
leaving a view is never rewarded. Where there is no evidence (outside the window) a distance counts
its cap: a model reaching out of the window is rendered on a larger canvas
(:func:`render_canvas`) whose pixels outside the window are at the cap, and a model with no contour
in the window (or behind the camera) counts the cap for the view and for each part group.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from services.body.model import DEFAULT_BODY, PART_GROUPS, PART_NAMES, BodyMesh, BodyModel, body_mesh, posed_vertices
from services.geometry.camera import Camera
from services.render.contour import chamfer_sum, contour_mask_reference, is_contour
from services.render.raster import rasterize, rasterize_faces
from services.verify.config import VerifyConfig

FloatArray = NDArray[np.float64]
GROUPS: tuple[str, ...] = tuple(PART_GROUPS)
MAX_CONTOUR_POINTS = 256
"""The image contour is subsampled evenly to at most this many points per view."""


@dataclass(frozen=True, eq=False)
class ViewObservation:
    """One camera's evidence about one person.

    Attributes
    ----------
    camera_index : int
        Index in the rig.
    camera : Camera
    window : (u0, v0, w, h) ints, pixels
        Where hypotheses are rendered (the ROI widened, clipped to the image).
    distance : (h, w) float32 array, image pixels
        Distance to the nearest image edge, truncated at the cap.
    scale : float
        Pre-processing scale: image pixels times ``scale`` are pixels at the matching scale.
    cap : float
        The truncation, image pixels.
    image : (h, w, 3) float32 array or None
        Normalised RGB of the window (for texture).
    contour : (M, 2) int array or None
        ``(row, col)`` in the window of the person's foreground contour above the hips (the improved
        mask's boundary; the model has no legs), for the image-to-model direction of the chamfer.
    """

    camera_index: int
    camera: Camera
    window: tuple[int, int, int, int]
    distance: NDArray[np.float32]
    scale: float
    cap: float
    image: NDArray[np.float32] | None = None
    contour: NDArray[np.int64] | None = None


def image_luminance(image: NDArray[np.generic]) -> float:
    """The mean ``R + G + B`` of an ``(H, W, 3)`` image (exact for integer images: an integer sum)."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) colour image, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.integer):
        return float(a.sum(dtype=np.int64)) / float(a.shape[0] * a.shape[1])
    return float(a.astype(np.float64).sum(axis=2).mean())


def normalised_rgb(image: NDArray[np.generic], luminance: float | None = None) -> NDArray[np.float32]:
    """``(H, W, 3)`` RGB (or BGR, the order is kept) divided by the image's mean ``R + G + B`` (section 3.7).

    Each channel averages about 1/3 over the image; multiplying every pixel by a constant (a global
    light change) leaves it unchanged. ``luminance`` (:func:`image_luminance` of the whole image)
    normalises a crop of an image as the whole image is normalised.
    """
    a = np.asarray(image, dtype=np.float32)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) colour image, got shape {a.shape}")
    lum = image_luminance(image) if luminance is None else float(luminance)
    out: NDArray[np.float32] = a / np.float32(max(lum, 1e-6))
    return out


@numba.njit(cache=True, nogil=True)
def _contour_sums(
    labels: NDArray[np.uint8],
    distance: NDArray[np.float32],
    group_of: NDArray[np.int64],
    points: NDArray[np.int64],
    cap: float,
) -> tuple[FloatArray, float]:
    """:func:`contour_sums`, compiled and unchecked (the caller guarantees ``group_of`` covers the labels)."""
    height, width = labels.shape
    n_groups = int(group_of.max()) + 1
    out = np.zeros((1 + n_groups, 2))
    # the contour pixels as (col, row) points, in row-major order, and the group of each
    pts = np.empty((height * width, 2), dtype=np.int64)
    grp = np.empty(height * width, dtype=np.int64)
    n = 0
    for r in range(height):
        for c in range(width):
            if is_contour(labels, r, c):
                pts[n, 0] = c
                pts[n, 1] = r
                grp[n] = group_of[labels[r, c]]
                n += 1
    # the same points group by group, each group in row-major order (a stable counting sort)
    start = np.zeros(n_groups + 1, dtype=np.int64)
    for k in range(n):
        start[grp[k] + 1] += 1
    for g in range(n_groups):
        start[g + 1] += start[g]
    fill = start[:-1].copy()
    by_group = np.empty((max(n, 1), 2), dtype=np.int64)
    for k in range(n):
        g = grp[k]
        by_group[fill[g], 0] = pts[k, 0]
        by_group[fill[g], 1] = pts[k, 1]
        fill[g] += 1
    # the distance is truncated already: no truncation (tau = inf) and no early exit here
    out[0, 0] = chamfer_sum(distance, pts, 0, n, 1, 0, 0, np.inf, None)
    out[0, 1] = n
    for g in range(n_groups):
        out[1 + g, 0] = chamfer_sum(distance, by_group, start[g], start[g + 1], 1, 0, 0, np.inf, None)
        out[1 + g, 1] = start[g + 1] - start[g]
    if n == 0 or points.shape[0] == 0:
        return out, np.nan
    cap2 = cap * cap
    total = 0.0
    for k in range(points.shape[0]):
        pr, pc = points[k, 0], points[k, 1]
        best = cap2
        for e in range(n):
            dr = pts[e, 1] - pr
            dc = pts[e, 0] - pc
            d2 = float(dr * dr + dc * dc)
            if d2 < best:
                best = d2
        total += np.sqrt(best)
    return out, total / points.shape[0]


def contour_sums(
    labels: NDArray[np.uint8],
    distance: NDArray[np.float32],
    group_of: NDArray[np.int64],
    points: NDArray[np.int64],
    cap: float,
) -> tuple[FloatArray, float]:
    """Chamfer sums of a rendered model against one observation.

    The model's contour pixels (:func:`services.render.contour.is_contour`) look up ``distance``
    (:func:`services.render.contour.chamfer_sum`, untruncated: the distance is truncated already).

    Parameters
    ----------
    labels : (H, W) uint8 array
        Part label of each pixel (0: background).
    distance : (H, W) float32 array, pixels
        Truncated distance to the nearest image edge.
    group_of : (L,) int array
        Part group (``>= 0``) of each label; ``L`` exceeds every label.
    points : (M, 2) int array
        ``(row, col)`` of the image contour, for the image-to-model direction.
    cap : float, pixels

    Returns
    -------
    sums : (1 + G, 2) float array
        The sum of ``distance`` over the contour pixels and their count, in row 0 for all, in row
        ``1 + g`` for group ``g``.
    back : float
        The mean over ``points`` of the distance to the nearest contour pixel, truncated at ``cap``
        (NaN without points or contour).

    Raises
    ------
    ValueError
        When the shapes or dtypes differ from the above or ``group_of`` misses a label.
    """
    lab = np.asarray(labels)
    dist = np.asarray(distance)
    if lab.dtype != np.uint8 or lab.ndim != 2 or dist.shape != lab.shape:
        raise ValueError(
            "labels must be an (H, W) uint8 image and distance of its shape, "
            f"got {lab.dtype} {lab.shape} and {dist.shape}"
        )
    g = np.asarray(group_of)
    if g.dtype.kind not in "iu" or g.ndim != 1 or g.size == 0 or g.min() < 0:
        raise ValueError(f"group_of must be a 1-D array of groups >= 0, got {g.dtype} with shape {g.shape}")
    if lab.size and int(lab.max()) >= len(g):
        raise ValueError(f"group_of has {len(g)} entries, the labels go up to {int(lab.max())}")
    p = np.asarray(points)
    if p.dtype.kind not in "iu" or p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must be an (M, 2) integer array, got {p.dtype} with shape {p.shape}")
    return _contour_sums(
        np.ascontiguousarray(lab),
        np.ascontiguousarray(dist, dtype=np.float32),
        np.ascontiguousarray(g, dtype=np.int64),
        np.ascontiguousarray(p, dtype=np.int64),
        float(cap),
    )


def contour_sums_reference(
    labels: NDArray[np.uint8],
    distance: NDArray[np.float32],
    group_of: NDArray[np.int64],
    points: NDArray[np.int64],
    cap: float,
) -> tuple[FloatArray, float]:
    """:func:`contour_sums` with numpy and OpenCV's distance transform (for tests)."""
    edges = contour_mask_reference(labels)
    n_groups = int(group_of.max()) + 1
    out = np.zeros((1 + n_groups, 2))
    out[0] = distance[edges].astype(np.float64).sum(), edges.sum()
    g = group_of[labels]
    for k in range(n_groups):
        sel = edges & (g == k) & (labels > 0)
        out[1 + k] = distance[sel].astype(np.float64).sum(), sel.sum()
    if not edges.any() or len(points) == 0:
        return out, float("nan")
    dt = cv2.distanceTransform(np.where(edges, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return out, float(np.minimum(dt[points[:, 0], points[:, 1]], cap).mean())


@dataclass(frozen=True, eq=False)
class Distances:
    """Distances of N hypotheses over C observations.

    Attributes
    ----------
    views : (N, C) float array, pixels at the matching scale
        ``D_c`` per observation (the cap where the model leaves the window).
    parts : (N, C, G) float array
        Per part group (:data:`GROUPS` order); the cap where the group has no contour pixel there.
    texture : (N, C) float array or None
        Texture distance per observation (normalised RGB); NaN in every row for an observation
        without an image.
    """

    views: FloatArray
    parts: FloatArray
    texture: FloatArray | None = None

    @property
    def shape_sum(self) -> FloatArray:
        """(N,) ``D_s`` of Eq. 6: the sum over the observations that measured it."""
        out: FloatArray = np.nansum(self.views, axis=1)
        return out

    @property
    def shape_count(self) -> NDArray[np.int64]:
        """(N,) observations that measured each hypothesis (every one, for every hypothesis)."""
        out: NDArray[np.int64] = np.isfinite(self.views).sum(axis=1)
        return out


class Measurer:
    """Renders hypotheses and measures their distances; holds the model mesh.

    Parameters
    ----------
    config : VerifyConfig
    body : BodyModel
    """

    def __init__(self, config: VerifyConfig, body: BodyModel = DEFAULT_BODY) -> None:
        self.config = config
        self.body = body
        self.mesh: BodyMesh = body_mesh(body, *config.mesh)
        self._face_label = (self.mesh.face_part + 1).astype(np.uint8)
        group_of = np.zeros(len(PART_NAMES) + 1, dtype=np.int64)
        for g, parts in enumerate(PART_GROUPS.values()):
            for p in parts:
                group_of[PART_NAMES.index(p) + 1] = g
        # the compiled sums index group_of by label unchecked: every face label must have a group
        if int(self._face_label.max()) >= len(group_of):
            raise ValueError("every part label of the mesh needs a part group")
        self._group_of = group_of

    def measure(
        self,
        observations: list[ViewObservation],
        poses: FloatArray,
        roots: FloatArray,
        texture: TextureModel | None = None,
        shape: bool = True,
    ) -> Distances:
        """Distances of hypotheses ``poses (N, 13)`` at ``roots (N, 3)`` in every observation.

        ``shape`` False measures the texture alone (``views`` and ``parts`` stay NaN): for hypotheses whose
        shape was measured already.

        Every observation measures every hypothesis (:func:`render_canvas`): the model's contour
        outside the window counts the cap, a model with no contour there counts the cap throughout
        (and each part group with no contour pixel there too), so that a hypothesis that leaves a view
        is never measured over fewer views. With a ``texture``, each observation with an image
        measures the texture distance of every hypothesis (the cap where the model shows no textured
        pixel); observations without an image measure none.
        """
        P = np.asarray(poses, dtype=np.float64).reshape(-1, 13)
        X = np.asarray(roots, dtype=np.float64).reshape(-1, 3)
        if P.shape[0] != X.shape[0]:
            raise ValueError(f"poses and roots must have the same length, got {P.shape[0]} and {X.shape[0]}")
        if texture is not None and texture.colors.shape[0] != self.mesh.faces.shape[0]:
            raise ValueError(
                f"texture has {texture.colors.shape[0]} triangles, the verification mesh {self.mesh.faces.shape[0]}"
            )
        N, C, G = P.shape[0], len(observations), len(GROUPS)
        views = np.full((N, C), np.nan)
        parts = np.full((N, C, G), np.nan)
        tex = np.full((N, C), np.nan)
        if N == 0 or C == 0:
            return Distances(views, parts, None if texture is None else tex)
        flat = posed_vertices(self.mesh, P, X, self.body).reshape(-1, 3)
        bw = self.config.back_weight
        tcap = self.config.texture_cap
        if texture is not None:
            tcolors = np.ascontiguousarray(texture.colors, dtype=np.float32)
            tvalid = np.ascontiguousarray(texture.valid, dtype=np.bool_)
        for c, ob in enumerate(observations):
            u0, v0, w, h = ob.window
            uv = (ob.camera.project(flat) - [u0, v0]).reshape(N, -1, 2)
            z = ob.camera.depth(flat).reshape(N, -1)
            points = ob.contour if ob.contour is not None else np.zeros((0, 2), dtype=np.int64)
            textured = texture is not None and ob.image is not None
            cap = ob.cap * ob.scale
            for n in range(N):
                canvas = render_canvas(uv[n], z[n], w, h)
                if canvas is None:
                    views[n, c] = cap
                    parts[n, c] = cap
                    if textured:
                        tex[n, c] = tcap
                    continue
                a0, b0, cw, ch = canvas
                distance, image, pts, at = ob.distance, ob.image, points, uv[n]
                if canvas != (0, 0, w, h):
                    # the window inside a larger canvas: no evidence outside it, the cap there
                    distance = np.full((ch, cw), ob.cap, dtype=np.float32)
                    distance[-b0 : h - b0, -a0 : w - a0] = ob.distance
                    pts = points + np.array([-b0, -a0], dtype=np.int64)
                    at = uv[n] - [a0, b0]
                    if ob.image is not None:
                        image = np.full((ch, cw, 3), np.nan, dtype=np.float32)
                        image[-b0 : h - b0, -a0 : w - a0] = ob.image
                if texture is None or image is None:
                    labels, _ = rasterize(at, z[n], self.mesh.faces, self._face_label, cw, ch)
                else:
                    ids, _ = rasterize_faces(at, z[n], self.mesh.faces, cw, ch)
                    labels = np.where(ids >= 0, self._face_label[np.maximum(ids, 0)], 0).astype(np.uint8)
                    tex[n, c] = _texture_distance(ids, image, tcolors, tvalid, tcap)
                if not shape:
                    continue
                sums, back = _contour_sums(labels, distance, self._group_of, pts, ob.cap)
                if sums[0, 1] > 0:
                    views[n, c] = sums[0, 0] / sums[0, 1] * ob.scale
                    if np.isfinite(back):
                        views[n, c] = (1.0 - bw) * views[n, c] + bw * back * ob.scale
                else:
                    views[n, c] = cap
                have = sums[1:, 1] > 0
                parts[n, c] = np.where(have, sums[1:, 0] / np.maximum(sums[1:, 1], 1) * ob.scale, cap)
        return Distances(views, parts, None if texture is None else tex)


def render_canvas(
    uv: FloatArray, depth: FloatArray, width: int, height: int, near: float = 1e-3
) -> tuple[int, int, int, int] | None:
    """Where a hypothesis is rendered for a ``width`` x ``height`` window: the window and the model.

    The canvas holds the window and the model's projection with a pixel to spare, so that the
    model's contour outside the window is measured (it counts the cap there) rather than clipped at
    the window's border; it reaches at most ``max(width, height)`` beyond the window on each side
    (a contour cut there counts the cap too).

    Parameters
    ----------
    uv : (V, 2) float array, pixels in the window
        The model's projected vertices.
    depth : (V,) float array, metres
        Their depth; vertices nearer than ``near`` are not drawn (:func:`services.render.raster.rasterize`).
    width, height : int

    Returns
    -------
    (a0, b0, w, h) ints or None
        The canvas in window pixels (``a0, b0 <= 0``); ``(0, 0, width, height)`` when the model lies
        inside the window; None when no part of the model's bounding box reaches into it.
    """
    front = depth > near
    if not front.any():
        return None
    p = uv[front]
    # pixel centres are at integer coordinates: the model covers at most ceil(min) .. floor(max)
    lo = np.ceil(p.min(axis=0)).astype(np.int64)
    hi = np.floor(p.max(axis=0)).astype(np.int64)
    if hi[0] < 0 or hi[1] < 0 or lo[0] >= width or lo[1] >= height:
        return None
    reach = max(width, height)
    a0, b0 = max(min(0, int(lo[0]) - 1), -reach), max(min(0, int(lo[1]) - 1), -reach)
    a1, b1 = min(max(width, int(hi[0]) + 2), width + reach), min(max(height, int(hi[1]) + 2), height + reach)
    return a0, b0, a1 - a0, b1 - b0


@dataclass(frozen=True, eq=False)
class TextureModel:
    """A texture map on the verification mesh: a normalised colour per triangle.

    Attributes
    ----------
    colors : (F, 3) float32 array
        Normalised colour of each triangle of the mesh (channel order of the images).
    valid : (F,) bool array
        Whether a triangle has a texture (untextured ones are skipped, like the paper's white areas).
    """

    colors: NDArray[np.float32]
    valid: NDArray[np.bool_]


@numba.njit(cache=True, nogil=True)
def _texture_distance(
    face_ids: NDArray[np.int32],
    image: NDArray[np.float32],
    colors: NDArray[np.float32],
    valid: NDArray[np.bool_],
    cap: float,
) -> float:
    """:func:`texture_distance`, compiled and unchecked."""
    height, width = face_ids.shape
    total = 0.0
    n = 0
    for r in range(height):
        for c in range(width):
            f = face_ids[r, c]
            if f < 0 or not valid[f]:
                continue
            d2 = 0.0
            for k in range(3):
                e = float(colors[f, k]) - float(image[r, c, k])
                d2 += e * e
            d = np.sqrt(d2)
            total += d if d < cap else cap  # NaN (no image colour) fails the test and counts the cap
            n += 1
    if n == 0:
        return float(cap)
    return total / n


def texture_distance(
    face_ids: NDArray[np.int32], image: NDArray[np.float32], texture: TextureModel, cap: float
) -> float:
    """Mean colour distance (Eq. 7's inner term) over the pixels whose triangle is textured.

    Each pixel's Euclidean distance in normalised RGB is truncated at ``cap``; a pixel without an
    image colour (NaN: outside the window) counts ``cap``, and so does a view with no textured pixel.

    Parameters
    ----------
    face_ids : (H, W) int32 array
        Triangle of each pixel (-1: none), as :func:`services.render.raster.rasterize_faces` gives.
    image : (H, W, 3) float32 array
        Normalised colours.
    texture : TextureModel
    cap : float
    """
    ids = np.asarray(face_ids)
    img = np.asarray(image)
    if ids.ndim != 2 or img.shape != (*ids.shape, 3):
        raise ValueError(f"need (H, W) face ids and an (H, W, 3) image, got {ids.shape} and {img.shape}")
    if ids.size and int(ids.max()) >= texture.colors.shape[0]:
        raise ValueError(f"face ids reach {int(ids.max())}, the texture has {texture.colors.shape[0]} triangles")
    return float(
        _texture_distance(
            np.ascontiguousarray(ids, dtype=np.int32),
            np.ascontiguousarray(img, dtype=np.float32),
            np.ascontiguousarray(texture.colors, dtype=np.float32),
            np.ascontiguousarray(texture.valid, dtype=np.bool_),
            float(cap),
        )
    )


def texture_distance_reference(
    face_ids: NDArray[np.int32], image: NDArray[np.float32], texture: TextureModel, cap: float
) -> float:
    """:func:`texture_distance` with numpy (for tests)."""
    f = face_ids.ravel()
    sel = f >= 0
    sel[sel] = texture.valid[f[sel]]
    if not sel.any():
        return float(cap)
    diff = texture.colors[f[sel]] - image.reshape(-1, 3)[sel]
    d = np.sqrt((diff.astype(np.float64) ** 2).sum(axis=1))
    return float(np.where(np.isfinite(d), np.minimum(d, cap), cap).mean())


def acquire_texture(
    measurer: Measurer,
    cameras: list[Camera],
    images: list[NDArray[np.uint8]],
    pose: FloatArray,
    root: FloatArray,
    min_pixels: int = 1,
) -> TextureModel:
    """A texture map from one pose seen in several cameras (section 3.7, at triangle resolution).

    Each triangle takes the mean normalised colour of its visible pixels (z-buffered, so parts
    occluded by other parts are not sampled) in the camera that sees it most frontally (smallest
    angle between its normal and the ray from the camera); triangles seen by no camera stay
    untextured.
    """
    if len(cameras) != len(images):
        raise ValueError(f"need one image per camera, got {len(cameras)} cameras and {len(images)} images")
    mesh = measurer.mesh
    V = posed_vertices(mesh, np.asarray(pose).reshape(1, 13), np.asarray(root).reshape(1, 3), measurer.body)[0]
    tri = V[mesh.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    centre = tri.mean(axis=1)
    F = len(mesh.faces)
    best = np.full(F, -np.inf)
    colors = np.zeros((F, 3), dtype=np.float32)
    for cam, img in zip(cameras, images, strict=True):
        ids, _ = rasterize_faces(cam.project(V), cam.depth(V), mesh.faces, cam.width, cam.height)
        norm = normalised_rgb(img).reshape(-1, 3)
        f = ids.ravel()
        sel = f >= 0
        counts = np.bincount(f[sel], minlength=F)
        sums = np.stack([np.bincount(f[sel], weights=norm[sel, ch], minlength=F) for ch in range(3)], axis=1)
        ray = cam.center - centre
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
        facing = np.abs((normal * ray).sum(axis=1))
        take = (counts >= min_pixels) & (facing > best)
        best[take] = facing[take]
        colors[take] = (sums[take] / counts[take, None]).astype(np.float32)
    return TextureModel(colors=colors, valid=np.isfinite(best))
