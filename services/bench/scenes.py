"""Rendered model scenes with ground-truth regions of interest, for tests and benchmarks.

:func:`render_views` renders people (the body model, part-coloured, over a textured background with
sensor noise) in every camera of a rig and builds the :class:`~services.preprocess.results.FramePreprocess`
that pre-processing would produce if it were perfect: the true silhouette as the improved mask, its
bounding box grown by the margin as the ROI (:func:`services.preprocess.views.mask_bounds` and
:func:`~services.preprocess.views.grown_box`, as pre-processing grows its boxes), the scale defined as in
:func:`services.preprocess.views.person_view`, visibility as there (at least ``min_visible_fraction`` of
the person inside the image), and Canny edges of the image near the mask
(:func:`services.preprocess.views.roi_edges`). The root estimate can be perturbed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig
from services.preprocess.config import PreprocessConfig
from services.preprocess.grid import pixels_per_metre
from services.preprocess.results import FramePreprocess, PersonDetection, PersonView
from services.preprocess.views import grown_box, mask_bounds, roi_edges
from services.render.model import ModelRenderer

FloatArray = NDArray[np.float64]

PART_COLOURS = np.array(
    [
        [0, 0, 0],
        [60, 60, 170],
        [200, 170, 150],
        [190, 160, 140],
        [60, 60, 170],
        [190, 160, 140],
        [200, 170, 150],
        [60, 60, 170],
        [190, 160, 140],
        [200, 170, 150],
    ],
    dtype=np.uint8,
)
"""BGR colour of each label (0 background, then :data:`services.body.model.PART_NAMES`)."""


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """A rendered frame: images per camera and the ideal pre-processing of it."""

    images: dict[str, NDArray[np.uint8]]
    preprocess: FramePreprocess


def textured_background(width: int, height: int, rng: np.random.Generator, block: int = 8) -> NDArray[np.uint8]:
    """A blocky random colour background ``(height, width, 3)`` uint8."""
    base = rng.integers(40, 200, size=(height // block + 1, width // block + 1, 3)).astype(np.uint8)
    out: NDArray[np.uint8] = np.kron(base, np.ones((block, block, 1), np.uint8))[:height, :width]
    return out


def render_views(
    rig: Rig,
    poses: FloatArray,
    roots: FloatArray,
    rng: np.random.Generator,
    root_noise_m: float = 0.0,
    config: PreprocessConfig | None = None,
    renderer: ModelRenderer | None = None,
    index: int = 0,
    backgrounds: dict[str, NDArray[np.uint8]] | None = None,
) -> RenderedFrame:
    """Render people and build their ideal pre-processing.

    Parameters
    ----------
    rig : Rig
    poses : (n, 13) float array, radians, world angles
    roots : (n, 3) float array, metres, world frame
    rng : numpy Generator
        Background, sensor noise and root-estimate noise.
    root_noise_m : float
        Standard deviation of the root estimate's error per axis.
    config : PreprocessConfig, optional
        ROI margin, scale definition, Canny parameters (defaults when None).
    """
    cfg = config or PreprocessConfig()
    r = renderer or ModelRenderer()
    P = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    X = np.atleast_2d(np.asarray(roots, dtype=np.float64))
    images: dict[str, NDArray[np.uint8]] = {}
    masks: dict[tuple[int, str], NDArray[np.bool_]] = {}
    inside: dict[tuple[int, str], float] = {}
    for cam in rig.cameras:
        bg = backgrounds[cam.name] if backgrounds else textured_background(cam.width, cam.height, rng)
        img = bg.astype(np.int16)
        depth = np.full((cam.height, cam.width), np.inf, np.float32)
        for k in range(len(P)):
            # rendered past the image borders, to tell how much of the person the image holds
            mx, my = cam.width // 2, cam.height // 2
            wide = r.render(cam, P[k], X[k], roi=(-mx, -my, cam.width + 2 * mx, cam.height + 2 * my))
            whole = int((wide.labels > 0).sum())
            out_labels = wide.labels[my : my + cam.height, mx : mx + cam.width]
            out_depth = wide.depth[my : my + cam.height, mx : mx + cam.width]
            sil = out_labels > 0
            inside[(k, cam.name)] = float(sil.sum()) / whole if whole else 0.0
            masks[(k, cam.name)] = sil
            nearer = sil & (out_depth < depth)
            img[nearer] = PART_COLOURS[out_labels[nearer]]
            depth[nearer] = out_depth[nearer]
        images[cam.name] = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    people, views = [], []
    for k in range(len(P)):
        estimate = X[k] + rng.normal(0.0, root_noise_m, size=3)
        people.append(
            PersonDetection(
                id=k,
                position=estimate,
                lower=X[k] - [0.4, 0.4, 1.2],
                upper=X[k] + [0.4, 0.4, 0.7],
                height_m=float(X[k][2] + 0.6),
                n_voxels=1000,
            )
        )
        for cam in rig.cameras:
            sil = masks[(k, cam.name)]
            ppm = pixels_per_metre(cam, estimate)
            scale = cfg.target_pixels_per_metre / ppm if cfg.scale_mode == "pixels_per_metre" else 1.0
            bounds = mask_bounds(sil)
            if bounds is None:
                views.append(
                    PersonView(k, cam.name, (0, 0, 0, 0), scale, np.zeros((0, 0), bool), np.zeros((0, 0), bool), False)
                )
                continue
            lo, hi = bounds
            if cfg.scale_mode == "height":
                scale = cfg.target_height_px / max(1.0, hi[1] - lo[1])
            box = grown_box(lo, hi, cfg.roi_margin, cam.width, cam.height)
            u0, v0, w, h = box
            mask = sil[v0 : v0 + h, u0 : u0 + w]
            edges = roi_edges(images[cam.name], box, mask, cfg)
            visible = inside[(k, cam.name)] >= cfg.min_visible_fraction
            views.append(PersonView(k, cam.name, box, float(scale), mask, edges, bool(visible)))
    foreground = {
        cam.name: np.any([masks[(k, cam.name)] for k in range(len(P))], axis=0)
        if len(P)
        else np.zeros((cam.height, cam.width), bool)
        for cam in rig.cameras
    }
    fp = FramePreprocess(index=index, people=tuple(people), views=tuple(views), foreground=foreground)
    return RenderedFrame(images=images, preprocess=fp)
