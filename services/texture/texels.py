"""Texels: a texture image per superquadric, parametrised by its own surface coordinates.

Each of the body's superquadrics (:data:`services.body.model.PART_NAMES`) carries an ``n_eta x n_omega``
texture image; texel ``(i, j)`` is the surface point at the centre of cell ``(i, j)`` of a regular grid
over latitude ``eta`` in ``(-pi/2, pi/2)`` and longitude ``omega`` in ``[-pi, pi)``
(:func:`services.body.superquadric.surface_at`). A texel moves with its part, so a texture acquired in one
pose is where it belongs in any other. Verification renders the model as triangles
(:class:`services.verify.Measurer`); :func:`texture_model` gives each triangle the mean colour of the known
texels in its cell, texels never seen staying unknown (the triangle then does not count in ``D_t``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import DEFAULT_BODY, PART_GROUPS, PART_NAMES, BodyModel, part_transforms
from services.body.superquadric import mesh_faces, surface_at
from services.verify.measures import TextureModel

FloatArray = NDArray[np.float64]
GROUP_OF_PART: NDArray[np.int64] = np.array(
    [next(g for g, parts in enumerate(PART_GROUPS.values()) if name in parts) for name in PART_NAMES], dtype=np.int64
)
"""Part group (:data:`PART_GROUPS` order) of each part."""


@dataclass(frozen=True, eq=False)
class TexelGrid:
    """Every texel of the body model, in its part's frame.

    Attributes
    ----------
    shape : (int, int)
        Texels per part along ``eta`` and ``omega``.
    part : (T,) int array
        Part index (:data:`PART_NAMES`) of each texel; ``T = 9 * n_eta * n_omega``, part by part, row-major.
    eta, omega : (T,) float arrays, radians
        Surface coordinates of the texel centres.
    local : (T, 3) float array, metres
        Surface points in the part's frame.
    normal : (T, 3) float array
        Outward unit normals there, in the part's frame.
    """

    shape: tuple[int, int]
    part: NDArray[np.int64]
    eta: FloatArray
    omega: FloatArray
    local: FloatArray
    normal: FloatArray

    def __len__(self) -> int:
        return int(self.part.shape[0])

    @property
    def group(self) -> NDArray[np.int64]:
        """(T,) part group (:data:`PART_GROUPS` order) of each texel."""
        out: NDArray[np.int64] = GROUP_OF_PART[self.part]
        return out


def texel_grid(body: BodyModel = DEFAULT_BODY, n_eta: int = 14, n_omega: int = 24) -> TexelGrid:
    """The texel grid of ``body`` with ``n_eta x n_omega`` texels per part.

    Normals are the cross product of the surface's derivatives along ``omega`` and ``eta`` (central
    differences), oriented away from the part's centre (the superquadrics are convex).
    """
    if n_eta < 2 or n_omega < 2:
        raise ValueError(f"need at least 2 x 2 texels per part, got {n_eta} x {n_omega}")
    eta = -np.pi / 2 + (np.arange(n_eta) + 0.5) * np.pi / n_eta
    omega = -np.pi + (np.arange(n_omega) + 0.5) * 2 * np.pi / n_omega
    E, W = (a.ravel() for a in np.meshgrid(eta, omega, indexing="ij"))
    h = 1e-4
    parts, locs, normals = [], [], []
    for k, p in enumerate(body.parts):
        x = surface_at(p.shape, E, W)
        de = surface_at(p.shape, E + h, W) - surface_at(p.shape, E - h, W)
        dw = surface_at(p.shape, E, W + h) - surface_at(p.shape, E, W - h)
        n = np.cross(dw, de)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        n *= np.where((n * x).sum(axis=1) < 0, -1.0, 1.0)[:, None]
        parts.append(np.full(len(E), k, dtype=np.int64))
        locs.append(x)
        normals.append(n)
    P = len(body.parts)
    return TexelGrid(
        shape=(n_eta, n_omega),
        part=np.concatenate(parts),
        eta=np.tile(E, P),
        omega=np.tile(W, P),
        local=np.concatenate(locs),
        normal=np.concatenate(normals),
    )


def posed_texels(
    grid: TexelGrid, pose: ArrayLike, root: ArrayLike, body: BodyModel = DEFAULT_BODY
) -> tuple[FloatArray, FloatArray]:
    """World positions ``(T, 3)`` (metres) and unit normals ``(T, 3)`` of the texels in one pose
    (``pose (13,)`` radians, ``root (3,)`` metres)."""
    T = part_transforms(np.asarray(pose).reshape(1, 13), np.asarray(root).reshape(1, 3), body)[0, grid.part]
    points: FloatArray = np.einsum("tab,tb->ta", T[:, :3, :3], grid.local) + T[:, :3, 3]
    normals: FloatArray = np.einsum("tab,tb->ta", T[:, :3, :3], grid.normal)
    return points, normals


def texel_faces(grid: TexelGrid, mesh: tuple[int, int]) -> NDArray[np.int64]:
    """``(T, 2)`` the two triangles of verification's mesh (:func:`services.body.model.body_mesh` with
    ``mesh = (n_eta, n_omega)``) whose cell holds each texel (-1 where a pole cell has one triangle)."""
    n_eta, n_omega = mesh
    per_part = len(mesh_faces(n_eta, n_omega))
    cell = np.full((n_eta - 1, n_omega, 2), -1, dtype=np.int64)
    f = 0
    # the face order of mesh_faces: row by row, the (a, b, d) triangle but at the first row, (a, d, c) but at the last
    for i in range(n_eta - 1):
        for j in range(n_omega):
            if i > 0:
                cell[i, j, 0] = f
                f += 1
            if i < n_eta - 2:
                cell[i, j, 1] = f
                f += 1
    row = np.clip(((grid.eta + np.pi / 2) / (np.pi / (n_eta - 1))).astype(np.int64), 0, n_eta - 2)
    col = np.floor((grid.omega + np.pi) / (2 * np.pi / n_omega)).astype(np.int64) % n_omega
    out = cell[row, col]
    return np.where(out >= 0, out + grid.part[:, None] * per_part, -1)


def texture_model(
    grid: TexelGrid, colors: NDArray[np.floating], known: NDArray[np.bool_], mesh: tuple[int, int]
) -> TextureModel:
    """The texture verification measures ``D_t`` with: each triangle of the mesh takes the mean of the
    known texels in its cell; a triangle with none stays untextured.

    Parameters
    ----------
    grid : TexelGrid
    colors : (T, 3) float array
        Normalised colour of each texel (anything where unknown).
    known : (T,) bool array
    mesh : (int, int)
        ``VerifyConfig.mesh``.
    """
    c = np.asarray(colors, dtype=np.float64)
    k = np.asarray(known, dtype=bool)
    if c.shape != (len(grid), 3) or k.shape != (len(grid),):
        raise ValueError(f"need ({len(grid)}, 3) colours and ({len(grid)},) known flags, got {c.shape} and {k.shape}")
    n_faces = len(mesh_faces(*mesh)) * len(PART_NAMES)
    faces = texel_faces(grid, mesh)
    sums = np.zeros((n_faces, 3))
    counts = np.zeros(n_faces)
    for side in range(2):
        sel = k & (faces[:, side] >= 0)
        np.add.at(sums, faces[sel, side], c[sel])
        np.add.at(counts, faces[sel, side], 1.0)
    valid = counts > 0
    out = np.zeros((n_faces, 3), dtype=np.float32)
    out[valid] = (sums[valid] / counts[valid, None]).astype(np.float32)
    return TextureModel(colors=out, valid=valid)
