"""Silhouettes, edge maps and part label masks of the body model.

The model's superquadrics are meshed once (:func:`services.body.model.body_mesh`); each
rendering poses the vertices, projects them through a perspective :class:`Camera` (with lens
distortion) or an :class:`OrthographicCamera` (exemplars), and rasterises the triangles with a
z-buffer (:mod:`services.render.raster`). Label ``k + 1`` marks part ``PART_NAMES[k]``; 0 is
background.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import (
    DEFAULT_BODY,
    PART_GROUPS,
    PART_NAMES,
    BodyMesh,
    BodyModel,
    as_poses,
    body_mesh,
    posed_vertices,
)
from services.geometry.camera import Camera, OrthographicCamera
from services.render.contour import contour_mask
from services.render.raster import rasterize

BoolImage = NDArray[np.bool_]

OCCLUSION_DEPTH_STEP = 0.04
"""Depth jump (metres) between neighbouring pixels of different parts that makes an internal edge."""


def silhouette_edges(mask: BoolImage) -> BoolImage:
    """Boundary pixels of a binary mask: foreground pixels with a 4-neighbour in the background.

    Pixels on the image border count as bordering the background (the contour pixel of
    :mod:`services.render.contour`, which every contour of the model uses).
    """
    return contour_mask(np.asarray(mask, dtype=bool))


def occlusion_edges(
    labels: NDArray[np.uint8], depth: NDArray[np.float32], step: float = OCCLUSION_DEPTH_STEP
) -> BoolImage:
    """Internal edges: pixels of one part next to a farther pixel of another part.

    Only the nearer side of a depth jump larger than ``step`` metres is marked, so joints
    between adjacent parts (same depth) are not edges but an arm in front of the torso is outlined.
    """
    out = np.zeros(labels.shape, dtype=bool)
    fg = labels > 0
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        la, lb = labels[tuple(a)], labels[tuple(b)]
        da, db = depth[tuple(a)], depth[tuple(b)]
        both = fg[tuple(a)] & fg[tuple(b)] & (la != lb)
        with np.errstate(invalid="ignore"):
            out[tuple(a)] |= both & (db - da > step)
            out[tuple(b)] |= both & (da - db > step)
    return out


@dataclass(frozen=True)
class ModelRendering:
    """One rendering of the model.

    Attributes
    ----------
    labels : (H, W) uint8 array
        ``k + 1`` where part ``PART_NAMES[k]`` is nearest, 0 elsewhere.
    depth : (H, W) float32 array
        Depth of the nearest surface (metres; ``inf`` where empty).
    offset : (int, int)
        ``(u0, v0)``: the image position of pixel ``[0, 0]`` (non-zero for a region of interest).
    """

    labels: NDArray[np.uint8]
    depth: NDArray[np.float32]
    offset: tuple[int, int] = (0, 0)

    @property
    def silhouette(self) -> BoolImage:
        """(H, W) bool: pixels covered by the model."""
        out: BoolImage = self.labels > 0
        return out

    def edges(self, internal: bool = False) -> BoolImage:
        """(H, W) bool edge map: the silhouette contour, plus occlusion edges if ``internal``."""
        e = silhouette_edges(self.silhouette)
        if internal:
            e |= occlusion_edges(self.labels, self.depth)
        return e

    def part_mask(self, part: str) -> BoolImage:
        """(H, W) bool: pixels where the named part is visible."""
        out: BoolImage = self.labels == PART_NAMES.index(part) + 1
        return out

    def group_mask(self, group: str) -> BoolImage:
        """(H, W) bool: pixels of a part group of :data:`PART_GROUPS` (``torso_head``, ``left_arm``, ``right_arm``)."""
        if group not in PART_GROUPS:
            raise ValueError(f"unknown part group {group!r}; expected one of {', '.join(PART_GROUPS)}")
        ids = [PART_NAMES.index(p) + 1 for p in PART_GROUPS[group]]
        out: BoolImage = np.isin(self.labels, ids)
        return out


class ModelRenderer:
    """Renders one body model; holds its mesh so that repeated renderings cost only the posing.

    Parameters
    ----------
    body : BodyModel
    n_eta, n_omega : int
        Mesh resolution per part (latitudes, longitudes). The default (10 x 14, about 2,000
        triangles) keeps silhouettes within about 1.5 pixels of the true superquadrics (the chords
        cut inside the curved torso) for a person 4 m from a 640x480 camera; tests check this.
    """

    def __init__(self, body: BodyModel = DEFAULT_BODY, n_eta: int = 10, n_omega: int = 14) -> None:
        self.body = body
        self.mesh: BodyMesh = body_mesh(body, n_eta, n_omega)
        self._face_label = (self.mesh.face_part + 1).astype(np.uint8)

    def vertices(self, pose: ArrayLike, root: ArrayLike | None = None) -> NDArray[np.float64]:
        """World vertices ``(V, 3)`` of one pose."""
        P, X = as_poses(pose, root)
        if P.shape[0] != 1:
            raise ValueError(f"render one pose at a time, got {P.shape[0]} (use silhouettes_orthographic for batches)")
        out: NDArray[np.float64] = posed_vertices(self.mesh, P, X, self.body)[0]
        return out

    def render(
        self, camera: Camera, pose: ArrayLike, root: ArrayLike, roi: tuple[int, int, int, int] | None = None
    ) -> ModelRendering:
        """Render a pose seen by a perspective camera.

        Parameters
        ----------
        camera : Camera
        pose : (13,) float array, radians
        root : (3,) float array, metres, world frame
        roi : (u0, v0, width, height), optional
            Render only this region of the image (pixel ``[0, 0]`` of the result is image pixel
            ``(u0, v0)``); the region may extend past the image.
        """
        V = self.vertices(pose, root)
        uv = camera.project(V)
        z = camera.depth(V)
        if roi is None:
            u0, v0, w, h = 0, 0, camera.width, camera.height
        else:
            u0, v0, w, h = (int(x) for x in roi)
        labels, depth = rasterize(uv - [u0, v0], z, self.mesh.faces, self._face_label, w, h, perspective=True)
        return ModelRendering(labels=labels, depth=depth, offset=(u0, v0))

    def render_orthographic(
        self, view: OrthographicCamera, pose: ArrayLike, root: ArrayLike | None = None
    ) -> ModelRendering:
        """Render a pose in an orthographic view (root at the origin unless given)."""
        V = self.vertices(pose, root)
        labels, depth = rasterize(
            view.project(V),
            view.depth(V),
            self.mesh.faces,
            self._face_label,
            view.width,
            view.height,
            perspective=False,
        )
        return ModelRendering(labels=labels, depth=depth)

    def silhouettes_orthographic(self, view: OrthographicCamera, poses: ArrayLike) -> NDArray[np.bool_]:
        """Silhouettes ``(N, H, W)`` of many poses (roots at the origin) in one orthographic view."""
        P, X = as_poses(poses)
        out = np.zeros((P.shape[0], view.height, view.width), dtype=bool)
        V = posed_vertices(self.mesh, P, X, self.body)
        for n in range(P.shape[0]):
            labels, _ = rasterize(
                view.project(V[n]),
                view.depth(V[n]),
                self.mesh.faces,
                self._face_label,
                view.width,
                view.height,
                perspective=False,
            )
            out[n] = labels > 0
        return out
