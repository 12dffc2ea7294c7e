"""Texture acquisition (section 3.7): the colours of a posed model's texels, seen in several cameras.

Each texel of :class:`~services.texture.texels.TexelGrid` is posed, and each camera samples it where

* it faces the camera (the cosine between its normal and the ray to the camera centre at least
  ``min_cos``),
* it projects into the image, and
* the ray from the camera centre reaches it before any other part of the posed model: rays are cast
  against the posed mesh with Open3D's ``RaycastingScene`` (self-occlusion; other people are not modelled).

Of the cameras that sample a texel, the one with the smallest angle between normal and viewing ray gives
its colour, in normalised RGB (``r = R / L`` with ``L`` the image's mean ``R + G + B``;
:func:`services.verify.measures.normalised_rgb`). Texels no camera samples stay unknown.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import DEFAULT_BODY, BodyModel, body_mesh, posed_vertices
from services.geometry.camera import Camera
from services.texture.texels import TexelGrid, posed_texels
from services.verify.measures import image_luminance

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TexelObservation:
    """One pose's texture, as the cameras saw it.

    Attributes
    ----------
    colors : (T, 3) float32 array
        Normalised colour per texel (channel order of the images; 0 where unseen).
    seen : (T,) bool array
        Whether some camera sampled the texel.
    cos : (T,) float array
        Cosine between normal and viewing ray of the camera that gave the colour (0 where unseen).
    camera : (T,) int array
        That camera's index (-1 where unseen).
    """

    colors: NDArray[np.float32]
    seen: NDArray[np.bool_]
    cos: FloatArray
    camera: NDArray[np.int64]


def first_hits(
    vertices: FloatArray, faces: NDArray[np.int32], origins: FloatArray, directions: FloatArray
) -> FloatArray:
    """Distance along each ray ``origins + t directions`` (unit directions, ``(R, 3)``) to the first triangle
    of the mesh ``vertices (V, 3)``, ``faces (F, 3)``; ``inf`` where a ray hits nothing (Open3D)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, dtype=np.uint32)),
    )
    rays = np.ascontiguousarray(np.concatenate([origins, directions], axis=1), dtype=np.float32)
    hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    out: FloatArray = hit["t_hit"].numpy().astype(np.float64)
    return out


def acquire(
    grid: TexelGrid,
    pose: ArrayLike,
    root: ArrayLike,
    cameras: Sequence[Camera],
    images: Sequence[NDArray[np.uint8] | None],
    *,
    body: BodyModel = DEFAULT_BODY,
    occluder_mesh: tuple[int, int] = (16, 24),
    occlusion_tolerance_m: float = 0.01,
    min_cos: float = 0.2,
) -> TexelObservation:
    """The texture of the model in ``pose (13,)`` at ``root (3,)`` seen in ``images`` (see the module notes).

    Parameters
    ----------
    grid : TexelGrid
    pose : (13,) float array, radians
    root : (3,) float array, metres, world frame
    cameras : sequence of Camera
    images : sequence of (H, W, 3) uint8 arrays or None
        One per camera, at its calibrated size; None: the camera takes no part.
    body : BodyModel
    occluder_mesh : (int, int)
        Latitudes and longitudes per part of the mesh that rays are cast against.
    occlusion_tolerance_m : float
        A texel is hidden when the model is hit more than this before it.
    min_cos : float
        Smallest cosine between normal and viewing ray that samples a texel.

    Raises
    ------
    ValueError
        When the cameras and images do not pair up or an image is not of its camera's size.
    """
    if len(cameras) != len(images):
        raise ValueError(f"need one image (or None) per camera, got {len(cameras)} cameras and {len(images)} images")
    points, normals = posed_texels(grid, pose, root, body)
    T = len(grid)
    best = np.zeros(T)
    colors = np.zeros((T, 3), dtype=np.float32)
    camera = np.full(T, -1, dtype=np.int64)
    used = [(k, cam, img) for k, (cam, img) in enumerate(zip(cameras, images, strict=True)) if img is not None]
    if not used:
        return TexelObservation(colors, np.zeros(T, dtype=bool), best, camera)
    mesh = body_mesh(body, *occluder_mesh)
    vertices = posed_vertices(mesh, np.asarray(pose).reshape(1, 13), np.asarray(root).reshape(1, 3), body)[0]
    for k, cam, img in used:
        a = np.asarray(img)
        if a.shape != (cam.height, cam.width, 3):
            raise ValueError(f"camera {k}: image of shape {a.shape}, its calibration says {cam.height}x{cam.width}x3")
        ray = points - cam.center
        dist = np.linalg.norm(ray, axis=1)
        ray /= np.maximum(dist, 1e-12)[:, None]
        cos = -(normals * ray).sum(axis=1)
        uv = cam.project(points)
        col, row = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
        cand = (cos >= max(min_cos, 1e-6)) & (cos > best) & (cam.depth(points) > 0)
        cand &= (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        idx = np.flatnonzero(cand)
        if idx.size == 0:
            continue
        hit = first_hits(vertices, mesh.faces, np.broadcast_to(cam.center, (idx.size, 3)), ray[idx])
        idx = idx[hit >= dist[idx] - occlusion_tolerance_m]
        lum = max(image_luminance(a), 1e-6)
        colors[idx] = a[row[idx], col[idx]].astype(np.float32) / np.float32(lum)
        best[idx] = cos[idx]
        camera[idx] = k
    return TexelObservation(colors, camera >= 0, best, camera)
