"""The empty scene of each camera estimated from the sequence itself, for sequences without ``background/``.

A batch job has the whole sequence at hand, so the background models start from an estimate made
from ``seed_median_frames`` frames spread evenly over all of it (:func:`sample_positions`), the
same estimate for every chunk:

1. the per-pixel median of the samples, each divided by its per-channel gain against the plain
   median (:func:`~services.preprocess.background.normalise_gains`): people who move about are gone;
2. ``seed_passes`` times: every sample goes through the background model seeded with the estimate
   (masks, carving and people, :func:`~services.preprocess.detect.detect_people`), and the estimate
   is made again as each pixel's median over the samples in which no person found so far covers it
   (:func:`masked_median`); a pixel with fewer than ``seed_min_samples`` such samples keeps its value
   (it is behind someone almost all the time, and the few samples left would be the ones in which
   that person was missed).

Step 2 removes a person who stood in a place for a long part of the sequence but not for most of
it. A person who stood in one place for *most* of it is in the median; the samples taken while
they are elsewhere find the place empty, and carve a "hole" of their shape there. A hole is told
from a person by not changing from one sample to the next (:func:`changed_fraction` over the
detection's own pixels; a person, even one standing still, moves their arms, head and body). In
the samples that find a hole, the camera sees the empty scene where the estimate has the person,
so the next estimate takes those pixels from the samples that agree with the hole's samples (and
not from the samples that show the person standing there).

Limitations: a person who never leaves their place, or moves so little that no sample shows what
is behind them, stays in the estimate and is missed; a person standing perfectly still (a
mannequin) in a place they later leave is taken for a hole and missed while they stand there.
Everything here is deterministic: the same samples give the same estimate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from services.preprocess.background import CameraBackground, Image, normalise_gains
from services.preprocess.config import PreprocessConfig
from services.preprocess.detect import FrameDetection, detect_people, person_pixels
from services.preprocess.grid import VoxelLookup
from services.preprocess.people import Person

BoolImage = NDArray[np.bool_]


def sample_positions(n: int, k: int) -> list[int]:
    """Up to ``k`` positions spread evenly over ``0 .. n - 1``, first and last included (fewer if ``n < k``)."""
    if n < 0 or k < 0:
        raise ValueError(f"sample_positions needs n >= 0 and k >= 0, got n={n}, k={k}")
    if n == 0 or k == 0:
        return []
    return sorted({round(x) for x in np.linspace(0, n - 1, k)})


def masked_median(stack: NDArray[np.uint8], valid: BoolImage) -> tuple[Image, NDArray[np.intp]]:
    """The per-pixel, per-channel median of the valid samples, and how many there were.

    Parameters
    ----------
    stack : (K, h, w, 3) uint8 array
    valid : (K, h, w) bool array

    Returns
    -------
    median : (h, w, 3) uint8 array
        ``np.median`` of each pixel's valid samples, rounded half to even as ``np.round`` does; 0
        where a pixel has none.
    count : (h, w) int array
    """
    if stack.ndim != 4 or stack.shape[3] != 3 or stack.dtype != np.uint8:
        raise ValueError(f"stack must be a (K, h, w, 3) uint8 array, got {stack.dtype} {stack.shape}")
    if valid.shape != stack.shape[:3]:
        raise ValueError(f"valid must be {stack.shape[:3]}, got {valid.shape}")
    v = stack.astype(np.int16)
    v[~valid] = 256  # sorts after every valid value
    v.sort(axis=0)
    n = valid.sum(axis=0)
    shape = (1, *v.shape[1:])
    lo = np.broadcast_to((np.maximum(n - 1, 0) // 2)[None, :, :, None], shape)
    hi = np.broadcast_to(np.minimum(n // 2, v.shape[0] - 1)[None, :, :, None], shape)
    a = np.take_along_axis(v, lo, axis=0)[0].astype(np.float64)
    b = np.take_along_axis(v, hi, axis=0)[0].astype(np.float64)
    med = np.where(n[..., None] > 0, np.round(0.5 * (a + b)), 0.0).astype(np.uint8)
    return med, n


def changed_fraction(a: Sequence[Image], b: Sequence[Image], masks: Sequence[BoolImage | None], level: float) -> float:
    """How much of a detection's pixels changed between two frames: the median over the cameras.

    Parameters
    ----------
    a, b : sequences of (h, w, 3) uint8 arrays
        The two frames, one image per camera (compensated for illumination).
    masks : sequence of (h, w) bool arrays or None
        The detection's pixels per camera (None or empty: the camera does not count).
    level : float
        Grey levels: a pixel changed when a channel differs by more than this.

    Returns
    -------
    float
        In [0, 1]; 1 when no camera sees the detection.
    """
    fractions = []
    for x, y, m in zip(a, b, masks, strict=True):
        if m is None or not m.any():
            continue
        d = np.abs(x[m].astype(np.int16) - y[m].astype(np.int16)).max(axis=1)
        fractions.append(float(np.mean(d > level)))
    return float(np.median(fractions)) if fractions else 1.0


def _models(
    estimate: Sequence[Image | None], own: Mapping[int, Sequence[Image]], lookup: VoxelLookup, config: PreprocessConfig
) -> list[CameraBackground]:
    models = []
    for c in range(lookup.n_cameras):
        model = CameraBackground(config, lookup.shapes[c])
        img = estimate[c]
        model.seed(list(own[c]) if img is None else [img])
        models.append(model)
    return models


def _own_pixels(lookup: VoxelLookup, person: Person, others: Sequence[Person], dilate: int) -> list[BoolImage | None]:
    """The person's pixels per camera, less the (dilated) pixels of the others."""
    own = person_pixels(lookup, [person], 0)
    if not others:
        return own
    cover = person_pixels(lookup, others, dilate)
    return [m if m is None or o is None else m & ~o for m, o in zip(own, cover, strict=True)]


def find_holes(detections: Sequence[FrameDetection], lookup: VoxelLookup, config: PreprocessConfig) -> list[list[bool]]:
    """Per sample and detection: whether it is a hole, not a person (see the module docstring).

    A detection is a hole when, against each neighbouring sample (the one before and the one after
    it), fewer than ``seed_static_fraction`` of its pixels changed by more than
    ``seed_change_level`` (:func:`changed_fraction`). Only its own pixels count: not those of the
    sample's other detections, nor those of the neighbour's detections more than
    ``person_separation_m`` away (someone passing in front of a hole changes its pixels). A sample
    without neighbours (a single one) has no holes.

    Parameters
    ----------
    detections : sequence of FrameDetection
        The samples in time order.
    lookup : VoxelLookup
    config : PreprocessConfig

    Returns
    -------
    list of list of bool
        Parallel to ``detections[k].people``.
    """
    dilate = config.selective_update_dilate_px
    out = []
    for k, det in enumerate(detections):
        neighbours = [j for j in (k - 1, k + 1) if 0 <= j < len(detections)]
        flags = []
        for n, person in enumerate(det.people):
            if not neighbours:
                flags.append(False)
                continue
            here = person.detection.position[:2]
            changes = []
            for j in neighbours:
                others = [q for m, q in enumerate(det.people) if m != n] + [
                    q
                    for q in detections[j].people
                    if np.linalg.norm(q.detection.position[:2] - here) > config.person_separation_m
                ]
                masks = _own_pixels(lookup, person, others, dilate)
                changes.append(changed_fraction(det.prepared, detections[j].prepared, masks, config.seed_change_level))
            flags.append(max(changes) < config.seed_static_fraction)
        out.append(flags)
    return out


def _mark(lookup: VoxelLookup, people: Sequence[Person], k: int, store: list[BoolImage], dilate: int) -> None:
    for c, m in enumerate(person_pixels(lookup, people, dilate)):
        if m is not None:
            store[c][k] |= m


def _check_samples(samples: Sequence[NDArray[np.uint8]], lookup: VoxelLookup) -> list[NDArray[np.uint8]]:
    if len(samples) != lookup.n_cameras:
        raise ValueError(f"samples must hold one stack per camera ({lookup.n_cameras}), got {len(samples)}")
    stacks = []
    for c, s in enumerate(samples):
        arr = np.asarray(s)
        if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[1:] != (*lookup.shapes[c], 3):
            raise ValueError(
                f"samples of camera {c} must be (K, {lookup.shapes[c][0]}, {lookup.shapes[c][1]}, 3) uint8, "
                f"got {arr.dtype} {arr.shape}"
            )
        stacks.append(arr)
    counts = sorted({s.shape[0] for s in stacks})
    if len(counts) != 1 or counts[0] == 0:
        raise ValueError(f"every camera needs the same number (>= 1) of samples, got {counts}")
    return stacks


def estimate_empty_scene(
    samples: Sequence[NDArray[np.uint8]],
    lookup: VoxelLookup,
    config: PreprocessConfig,
    own: Mapping[int, Sequence[Image]] | None = None,
) -> list[Image | None]:
    """Each camera's empty scene from frames spread over a sequence (see the module docstring).

    Parameters
    ----------
    samples : sequence of (K, h, w, 3) uint8 arrays
        One per camera in rig order: the same K frames in time order, at processing resolution
        (``lookup.shapes``).
    lookup : VoxelLookup
    config : PreprocessConfig
        ``seed_passes``, ``seed_min_samples``, ``seed_change_level``, ``seed_static_fraction`` and
        everything the detection of people uses.
    own : mapping of camera position to images, optional
        Cameras with their own empty-scene frames (processing resolution): their models are seeded
        with them, and they get no estimate.

    Returns
    -------
    list of (h, w, 3) uint8 arrays or None
        Per camera, the estimate at processing resolution, in the illumination of the median; None
        for the cameras in ``own``.

    Raises
    ------
    ValueError
        If the samples are not one stack per camera of the lookup, with the same number of frames
        and the processing resolution.
    """
    stacks = _check_samples(samples, lookup)
    mine = {c: list(v) for c, v in (own or {}).items() if len(v)}
    stacks = [s if c in mine else normalise_gains(s, config.gain_stride_px) for c, s in enumerate(stacks)]
    estimate: list[Image | None] = [
        None if c in mine else np.median(s, axis=0).round().astype(np.uint8) for c, s in enumerate(stacks)
    ]
    if all(e is None for e in estimate):
        return estimate
    # the models that judge the samples must not learn from them
    judge = replace(config, selective_update=True)
    dilate = config.selective_update_dilate_px
    # what the passes find accumulates: a person found once stays out of the median
    people_px = [np.zeros(s.shape[:3], dtype=bool) for s in stacks]
    hole_px = [np.zeros(s.shape[:3], dtype=bool) for s in stacks]
    for _ in range(config.seed_passes):
        models = _models(estimate, mine, lookup, judge)
        detections = [detect_people(models, lookup, [s[k] for s in stacks], judge) for k in range(len(stacks[0]))]
        for k, (det, flags) in enumerate(zip(detections, find_holes(detections, lookup, config), strict=True)):
            _mark(lookup, [p for p, h in zip(det.people, flags, strict=True) if not h], k, people_px, dilate)
            _mark(lookup, [p for p, h in zip(det.people, flags, strict=True) if h], k, hole_px, dilate)
        changed = False
        for c, stack in enumerate(stacks):
            old = estimate[c]
            if old is None:
                continue
            valid = ~people_px[c]
            in_hole = hole_px[c] & valid
            confirmed = np.zeros(stack.shape[1:3], dtype=bool)
            if in_hole.any():
                empty, count = masked_median(stack, in_hole)
                confirmed = count > 0
                alike = np.abs(stack.astype(np.int16) - empty.astype(np.int16)).max(axis=3) <= config.seed_change_level
                valid &= ~confirmed[None] | alike
            new, count = masked_median(stack, valid)
            enough = (count >= config.seed_min_samples) | (confirmed & (count > 0))
            new = np.where(enough[..., None], new, old)
            changed |= not np.array_equal(new, old)
            estimate[c] = new
        if not changed:
            break
    return estimate
