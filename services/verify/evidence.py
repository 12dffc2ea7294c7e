"""The image evidence about one person in one frame, as the later stages need it again.

Verification scores a hypothesis against each camera's evidence: the pre-processing's Canny edges
and improved foreground mask in the person's region of interest, and (for texture) the image's
colours around it. Stage 1 verifies its detections; the trajectory stage later verifies
predictions, the texture stage acquires textures and the particle filter weighs particles against
the same evidence, in another process and often on another machine. :class:`PersonEvidence` is
what the pre-processing derived, in compact form (what stage 1 stores per person and frame: edges
and mask at the image's own resolution inside the region of interest, and the rendering window);
the colours are the frame's images themselves, which every stage can read from the stored
sequence. :func:`observations` turns evidence (and, for texture, the frame's images) into the
:class:`~services.verify.measures.ViewObservation` list that :func:`~services.verify.verify.verify`
measures against. Stage 1 itself verifies through :func:`observations` of the evidence it stores,
so a hypothesis scores identically in both stages.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig
from services.geometry.distance import distance_transform
from services.preprocess.results import FramePreprocess
from services.render.model import silhouette_edges
from services.verify.config import VerifyConfig
from services.verify.measures import MAX_CONTOUR_POINTS, ViewObservation, image_luminance, normalised_rgb

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ViewEvidence:
    """One camera's evidence about one person.

    Attributes
    ----------
    camera : str
        Camera name (in the rig).
    bbox : (u0, v0, w, h) ints, pixels
        The region of interest in the full image (``w``, ``h`` > 0).
    window : (u0, v0, w, h) ints, pixels
        Where hypotheses are rendered: ``bbox`` widened by ``VerifyConfig.window_pad`` on each side,
        clipped to the image.
    scale : float
        Pre-processing scale (image pixels times ``scale`` are pixels at the matching scale).
    visible : bool
        Whether enough of the person's voxels project into this image (``PersonView.visible``).
    edges : (h, w) bool array
        Canny edges of the region of interest near the improved mask (``bbox`` size).
    mask : (h, w) bool array
        The improved foreground mask (the person's voxels projected back; ``bbox`` size).
    """

    camera: str
    bbox: tuple[int, int, int, int]
    window: tuple[int, int, int, int]
    scale: float
    visible: bool
    edges: NDArray[np.bool_]
    mask: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class PersonEvidence:
    """Every camera's evidence about one person in one frame.

    Attributes
    ----------
    position : (3,) float array, metres, world frame
        The pre-processing's root estimate (where the hips are assumed for the foreground contour).
    views : tuple of ViewEvidence
        In rig order; cameras where the person's region of interest is empty are left out.
    """

    position: FloatArray
    views: tuple[ViewEvidence, ...]


def window_of(bbox: tuple[int, int, int, int], pad: float, width: int, height: int) -> tuple[int, int, int, int]:
    """``bbox`` widened by ``pad`` times its size on each side and clipped to a ``width`` x ``height`` image."""
    u0, v0, w, h = bbox
    pu, pv = int(np.rint(w * pad)), int(np.rint(h * pad))
    a0, b0 = max(u0 - pu, 0), max(v0 - pv, 0)
    a1, b1 = min(u0 + w + pu, width), min(v0 + h + pv, height)
    return a0, b0, a1 - a0, b1 - b0


def gather_evidence(frame: FramePreprocess, person: int, rig: Rig, config: VerifyConfig) -> PersonEvidence:
    """The evidence about one person of a pre-processed frame.

    Parameters
    ----------
    frame : FramePreprocess
    person : int
        ``PersonDetection.id``.
    rig : Rig
    config : VerifyConfig
        Its ``window_pad`` sets the rendering windows.

    Raises
    ------
    ValueError
        If the frame has no such person.
    """
    ids = [p.id for p in frame.people]
    if person not in ids:
        raise ValueError(f"frame {frame.index} has no person {person}; it has {ids}")
    views = []
    for view in frame.views_of(person):
        _, _, w, h = view.bbox
        if w == 0 or h == 0:
            continue
        cam = rig.cameras[rig.names.index(view.camera)]
        window = window_of(view.bbox, config.window_pad, cam.width, cam.height)
        views.append(
            ViewEvidence(
                camera=view.camera,
                bbox=tuple(int(x) for x in view.bbox),  # type: ignore[arg-type]
                window=window,
                scale=float(view.scale),
                visible=bool(view.visible),
                edges=np.ascontiguousarray(view.edges, dtype=bool),
                mask=np.ascontiguousarray(view.mask, dtype=bool),
            )
        )
    position = np.asarray(frame.people[ids.index(person)].position, dtype=np.float64)
    return PersonEvidence(position=position, views=tuple(views))


def observations(
    evidence: PersonEvidence,
    rig: Rig,
    config: VerifyConfig,
    images: Mapping[str, NDArray[np.uint8]] | None = None,
) -> list[ViewObservation]:
    """The observations verification measures against, one per camera that sees the person.

    Every visible view takes part (``ViewEvidence.visible``; one without edges has every distance at
    the cap), for every hypothesis alike. Its distance transform of the edges is
    truncated at ``dt_cap_px`` (at the matching scale); with ``back_weight`` > 0 it also carries the
    foreground contour above the hips (``hip_drop_m`` below the root estimate), subsampled to at most
    :data:`MAX_CONTOUR_POINTS` points; with the frame's ``images`` (camera name to ``(H, W, 3)`` uint8,
    for the texture distance), the window in normalised RGB (:func:`normalised_rgb` of the whole image).
    """
    out = []
    luminance: dict[str, float] = {}
    for view in evidence.views:
        if not view.visible:
            continue
        k = rig.names.index(view.camera)
        cam = rig.cameras[k]
        u0, v0, w, h = view.bbox
        a0, b0, ww, wh = view.window
        edges = np.zeros((wh, ww), dtype=np.uint8)
        edges[v0 - b0 : v0 - b0 + h, u0 - a0 : u0 - a0 + w] = view.edges
        dt = distance_transform(edges > 0)
        cap = config.dt_cap_px / max(float(view.scale), 1e-9)
        contour = None
        if config.back_weight > 0:
            mask = np.zeros((wh, ww), dtype=bool)
            mask[v0 - b0 : v0 - b0 + h, u0 - a0 : u0 - a0 + w] = view.mask
            hip = cam.project(evidence.position - [0.0, 0.0, config.hip_drop_m])[0]
            rows, cols = np.nonzero(silhouette_edges(mask))
            above = rows + b0 < hip[1]
            contour = np.stack([rows[above], cols[above]], axis=1).astype(np.int64)
            contour = np.ascontiguousarray(contour[:: max(1, -(-len(contour) // MAX_CONTOUR_POINTS))])
        image = None
        if images is not None and view.camera in images:
            full = images[view.camera]
            if view.camera not in luminance:
                luminance[view.camera] = image_luminance(full)
            image = np.ascontiguousarray(normalised_rgb(full[b0 : b0 + wh, a0 : a0 + ww], luminance[view.camera]))
        out.append(
            ViewObservation(
                camera_index=k,
                camera=cam,
                window=view.window,
                distance=np.minimum(dt, cap).astype(np.float32),
                scale=float(view.scale),
                cap=float(cap),
                image=image,
                contour=contour,
            )
        )
    return out


def observe(
    frame: FramePreprocess,
    person: int,
    rig: Rig,
    config: VerifyConfig,
    images: dict[str, NDArray[np.uint8]] | None = None,
) -> list[ViewObservation]:
    """The observations of one person in one pre-processed frame: :func:`observations` of
    :func:`gather_evidence` (the same path stage 1 and the later stages take)."""
    return observations(gather_evidence(frame, person, rig, config), rig, config, images)
