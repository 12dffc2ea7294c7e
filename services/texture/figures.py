"""Pictures of an adapted texture (``posetrellis run --debug-dir``): the textured model from several
viewpoints (like the paper's Figure 3; parts with no known texel are white) and the texture maps over time
(like its Figure 4). Pure: arrays in, ``(H, W, 3)`` uint8 images out (channel order of the input images).

Texels hold normalised colours (``R / L`` with ``L`` the image's mean ``R + G + B``); they are shown at a
luminance of ``display_luminance`` (384: a mid-grey pixel of a mid-grey image shows mid-grey).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import DEFAULT_BODY, PART_NAMES, BodyModel, body_mesh, posed_vertices
from services.geometry.camera import Camera
from services.render.raster import rasterize_faces
from services.texture.adapt import TrackTexture
from services.texture.texels import TexelGrid, texture_model

WHITE = 255
DISPLAY_LUMINANCE = 384.0


def _display(colors: NDArray[np.floating], luminance: float) -> NDArray[np.uint8]:
    out: NDArray[np.uint8] = np.clip(np.asarray(colors, dtype=np.float64) * luminance, 0, 255).astype(np.uint8)
    return out


def model_views(
    grid: TexelGrid,
    texture: TrackTexture,
    pose: ArrayLike,
    root: ArrayLike,
    *,
    body: BodyModel = DEFAULT_BODY,
    views: int = 4,
    size: tuple[int, int] = (240, 180),
    distance_m: float = 2.6,
    display_luminance: float = DISPLAY_LUMINANCE,
) -> NDArray[np.uint8]:
    """The textured model in ``pose (13,)`` at ``root (3,)`` seen from ``views`` directions around it, side by side.

    Each mesh cell of a per-part ``(n_eta + 1) x n_omega`` mesh (one texel per cell) shows its texel; unknown
    texels are white, the background light grey.
    """
    n_eta, n_omega = grid.shape
    mesh_shape = (n_eta + 1, n_omega)
    mesh = body_mesh(body, *mesh_shape)
    tm = texture_model(grid, texture.mean, texture.known, mesh_shape)
    colors = np.where(tm.valid[:, None], _display(tm.colors, display_luminance), WHITE).astype(np.uint8)
    V = posed_vertices(mesh, np.asarray(pose).reshape(1, 13), np.asarray(root).reshape(1, 3), body)[0]
    centre = np.asarray(root, dtype=np.float64).reshape(3) + np.array([0.0, 0.0, 0.15])
    h, w = size
    heading = float(np.asarray(pose).reshape(13)[0])
    out = []
    for k in range(views):
        a = heading + 2 * np.pi * k / views
        eye = centre + distance_m * np.array([np.cos(a), np.sin(a), 0.15])
        cam = Camera.look_at(f"v{k}", eye, centre, w, h, 1.1 * h)
        ids, _ = rasterize_faces(cam.project(V), cam.depth(V), mesh.faces, w, h)
        img = np.full((h, w, 3), 200, dtype=np.uint8)
        img[ids >= 0] = colors[ids[ids >= 0]]
        out.append(img)
    return np.concatenate(out, axis=1)


def texture_maps(
    grid: TexelGrid,
    textures: Sequence[TrackTexture],
    *,
    texel_px: int = 6,
    display_luminance: float = DISPLAY_LUMINANCE,
) -> NDArray[np.uint8]:
    """The texture maps of several moments, one row each: per part (:data:`PART_NAMES` order) its
    ``n_eta x n_omega`` texels (``+z`` pole up, ``omega`` from ``-pi`` left), unknown ones white."""
    n_eta, n_omega = grid.shape
    rows = []
    for t in textures:
        colors = np.where(t.known[:, None], _display(t.mean, display_luminance), WHITE).astype(np.uint8)
        tiles = []
        for p in range(len(PART_NAMES)):
            tile = colors[grid.part == p].reshape(n_eta, n_omega, 3)[::-1]
            tile = np.kron(tile, np.ones((texel_px, texel_px, 1), dtype=np.uint8))
            tiles.append(np.pad(tile, ((2, 2), (2, 2), (0, 0)), constant_values=80))
        rows.append(np.concatenate(tiles, axis=1))
    if not rows:
        raise ValueError("no textures to draw")
    return np.concatenate(rows, axis=0)
