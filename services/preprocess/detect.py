"""One frame's people from the cameras' background models: masks, carving, people, and their pixels.

The step that :func:`services.preprocess.pipeline.process_frame` runs on every frame and that the
empty-scene estimate (:mod:`services.preprocess.empty_scene`) runs on frames spread over a sequence.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from services.preprocess.background import CameraBackground, Image
from services.preprocess.carve import Carving, carve
from services.preprocess.config import PreprocessConfig
from services.preprocess.grid import VoxelLookup
from services.preprocess.people import Person, find_people

BoolImage = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class FrameDetection:
    """What the background models say of one frame.

    Attributes
    ----------
    prepared : list of (h, w, 3) uint8 arrays
        Each camera's frame at processing resolution, compensated for illumination (rig order).
    masks : list of (h, w) bool arrays
        The cleaned foreground masks.
    failed : list of bool
        Cameras whose mask covers more than ``max_foreground_fraction`` of the image (no votes).
    carving : Carving
    people : list of Person
    timings_ms : dict
        Wall milliseconds of the steps: ``background``, ``carve``, ``people``.
    """

    prepared: list[Image]
    masks: list[BoolImage]
    failed: list[bool]
    carving: Carving
    people: list[Person]
    timings_ms: dict[str, float]


def detect_people(
    models: Sequence[CameraBackground],
    lookup: VoxelLookup,
    frames: Sequence[NDArray[np.uint8]],
    config: PreprocessConfig,
) -> FrameDetection:
    """Foreground masks of one frame's images (rig order), volume carving and people.

    The models are not updated (with ``selective_update``; without it, :meth:`CameraBackground.foreground`
    learns the frame).
    """
    t0 = time.perf_counter()
    prepared: list[Image] = []
    masks: list[BoolImage] = []
    failed: list[bool] = []
    usable = 0
    for c, model in enumerate(models):
        img = model.prepare(frames[c])
        m = model.foreground(img)
        prepared.append(img)
        masks.append(m)
        bad = float(m.mean()) > config.max_foreground_fraction
        failed.append(bad)
        if not bad:
            usable |= 1 << c
    t1 = time.perf_counter()
    carving = carve(lookup, masks, config, usable)
    t2 = time.perf_counter()
    people = find_people(carving.indices, lookup.grid, config, lookup, carving.used, masks)
    t3 = time.perf_counter()
    timings = {"background": 1e3 * (t1 - t0), "carve": 1e3 * (t2 - t1), "people": 1e3 * (t3 - t2)}
    return FrameDetection(prepared, masks, failed, carving, people, timings)


def person_pixels(lookup: VoxelLookup, people: Sequence[Person], dilate_px: int) -> list[BoolImage | None]:
    """The pixels the people's voxels project to, per camera at processing resolution, dilated.

    Parameters
    ----------
    lookup : VoxelLookup
    people : sequence of Person
    dilate_px : int
        Radius of the dilation (an ellipse of ``2 * dilate_px + 1`` pixels; 0: none).

    Returns
    -------
    list of (h, w) bool arrays or None
        One per camera in rig order; None for every camera when there are no people.
    """
    if not people:
        return [None] * lookup.n_cameras
    flat_idx = np.concatenate([np.ravel_multi_index(p.voxels.T, lookup.grid.shape) for p in people])
    out: list[BoolImage | None] = []
    d = 2 * dilate_px + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
    for c in range(lookup.n_cameras):
        h, w = lookup.shapes[c]
        px = lookup.pixel[c, flat_idx]
        px = px[px >= 0] - lookup.offsets[c]
        m = np.zeros(h * w, dtype=np.uint8)
        m[px] = 1
        m2 = m.reshape(h, w)
        if d > 1:
            m2 = np.asarray(cv2.dilate(m2, kernel), dtype=np.uint8)
        out.append(m2 > 0)
    return out
