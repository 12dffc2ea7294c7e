"""Pre-processing of a sequence chunk by chunk (paper section 3.3).

Per frame: foreground masks per camera (:mod:`~services.preprocess.background`), volume carving
(:mod:`~services.preprocess.carve`), people as connected voxel components
(:mod:`~services.preprocess.people`), and per person and view the ROI, scale, improved mask and
edges (:mod:`~services.preprocess.views`).

Determinism under chunking
--------------------------
The background models carry state from frame to frame, so the result of a frame depends on what
the models saw before it. :func:`preprocess_chunk` builds them from scratch for every chunk, from
the sequence alone:

1. seed: the camera's ``background/`` frames if it has any, else the per-pixel median of
   ``seed_median_frames`` frames spread evenly over the *whole* sequence (``all_indices``);
2. warm-up: the ``warmup_frames`` frames of ``all_indices`` just before the chunk's first frame
   (fewer at the start of the sequence);
3. the chunk's frames in order.

So a frame's result depends only on the sequence, the configuration and where its chunk starts.
With the chunks of :func:`chunk_bounds` (``chunk_frames`` consecutive frames), it is the same
whichever worker runs which chunk in whatever order; :class:`Preprocessor` does the same thing
frame by frame (it restarts the models at each chunk start) and gives identical results.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig
from services.preprocess.background import CameraBackground, median_image, to_processing
from services.preprocess.carve import carve
from services.preprocess.config import PreprocessConfig
from services.preprocess.grid import VoxelLookup, make_grid, voxel_lookup
from services.preprocess.people import Person, find_people
from services.preprocess.results import FramePreprocess
from services.preprocess.views import frame_views

ReadFrame = Callable[[str, int], NDArray[np.uint8]]

_LOOKUPS: OrderedDict[str, VoxelLookup] = OrderedDict()
_LOOKUPS_LOCK = threading.Lock()
_LOOKUPS_MAX = 4


def chunk_bounds(all_indices: Sequence[int], config: PreprocessConfig) -> list[list[int]]:
    """The chunks of a sequence: consecutive runs of ``chunk_frames`` frame indices (the last may be shorter)."""
    idx = [int(i) for i in all_indices]
    n = config.chunk_frames
    return [idx[k : k + n] for k in range(0, len(idx), n)]


def lookup_for(rig: Rig, config: PreprocessConfig) -> VoxelLookup:
    """The voxel grid and its projection into the rig (memoised on the rig and the grid parameters)."""
    key = json.dumps(
        [
            rig.to_dict()["cameras"],
            config.voxel_size_m,
            config.grid_bounds,
            config.grid_z_range_m,
            config.coverage_heights_m,
            config.coverage_min_views,
            config.coverage_margin_m,
            config.coverage_step_m,
            config.bgs_scale,
            config.carve_block,
        ]
    )
    with _LOOKUPS_LOCK:
        if key in _LOOKUPS:
            _LOOKUPS.move_to_end(key)
            return _LOOKUPS[key]
    lookup = voxel_lookup(make_grid(rig, config), rig, config.bgs_scale, config.carve_block)
    with _LOOKUPS_LOCK:
        _LOOKUPS[key] = lookup
        while len(_LOOKUPS) > _LOOKUPS_MAX:
            _LOOKUPS.popitem(last=False)
    return lookup


def _check_inputs(
    rig: Rig, all_indices: Sequence[int], config: PreprocessConfig, backgrounds: Mapping[str, Sequence[NDArray]] | None
) -> list[int]:
    if len(rig) < config.carve_min_votes:
        raise ValueError(
            f"the rig has {len(rig)} camera(s) but carving needs carve_min_votes = {config.carve_min_votes}"
        )
    idx = [int(i) for i in all_indices]
    if not idx:
        raise ValueError("all_indices is empty: a sequence needs at least one frame")
    if any(b <= a for a, b in itertools.pairwise(idx)):
        raise ValueError("all_indices must be strictly increasing frame indices")
    if backgrounds is not None:
        unknown = sorted(set(backgrounds) - set(rig.names))
        if unknown:
            raise ValueError(
                f"backgrounds for unknown camera(s) {', '.join(unknown)}; cameras are {', '.join(rig.names)}"
            )
    return idx


def _read(read_frame: ReadFrame, rig: Rig, camera: str, index: int) -> NDArray[np.uint8]:
    img = np.asarray(read_frame(camera, index))
    cam = rig[camera]
    if img.shape[:2] != (cam.height, cam.width):
        raise ValueError(
            f"frame {index} of camera {camera!r} is {img.shape[1]}x{img.shape[0]} but the camera is "
            f"{cam.width}x{cam.height}"
        )
    return img


def start_models(
    read_frame: ReadFrame,
    rig: Rig,
    lookup: VoxelLookup,
    all_indices: Sequence[int],
    start: int,
    config: PreprocessConfig,
    backgrounds: Mapping[str, Sequence[NDArray]] | None = None,
) -> dict[str, CameraBackground]:
    """Background models ready for the frame at position ``start`` of ``all_indices``: seeded, then warmed up."""
    models: dict[str, CameraBackground] = {}
    idx = list(all_indices)
    n_seed = min(config.seed_median_frames, len(idx))
    seed_pos = sorted({round(x) for x in np.linspace(0, len(idx) - 1, n_seed)}) if n_seed else []
    warm = idx[max(0, start - config.warmup_frames) : start]
    for c, cam in enumerate(rig.cameras):
        model = CameraBackground(config, lookup.shapes[c])
        own = list(backgrounds.get(cam.name, [])) if backgrounds else []
        if own:
            model.seed(own)
        elif seed_pos:
            model.seed(
                [
                    median_image(
                        [to_processing(_read(read_frame, rig, cam.name, idx[p]), lookup.shapes[c]) for p in seed_pos],
                        config.gain_stride_px,
                    )
                ]
            )
        for i in warm:
            model.learn(_read(read_frame, rig, cam.name, i))
        models[cam.name] = model
    return models


def _protect_masks(
    lookup: VoxelLookup, people: list[Person], config: PreprocessConfig
) -> list[NDArray[np.bool_] | None]:
    """The people's pixels per camera at processing resolution, dilated: what selective update keeps out."""
    if not people:
        return [None] * lookup.n_cameras
    flat_idx = np.concatenate([np.ravel_multi_index(p.voxels.T, lookup.grid.shape) for p in people])
    out: list[NDArray[np.bool_] | None] = []
    d = 2 * config.selective_update_dilate_px + 1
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


def process_frame(
    models: Mapping[str, CameraBackground],
    lookup: VoxelLookup,
    rig: Rig,
    frames: Mapping[str, NDArray[np.uint8]],
    index: int,
    config: PreprocessConfig,
) -> FramePreprocess:
    """Pre-process one frame with the cameras' background models (which it updates)."""
    c0 = time.thread_time()
    t0 = time.perf_counter()
    prepared = []
    masks = []
    usable = 0
    failed = []
    for c, cam in enumerate(rig.cameras):
        model = models[cam.name]
        img = model.prepare(frames[cam.name])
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
    protect = _protect_masks(lookup, people, config)
    for c, cam in enumerate(rig.cameras):
        models[cam.name].update(prepared[c], protect[c], failed=failed[c])
    t4 = time.perf_counter()
    foreground = {}
    for c, cam in enumerate(rig.cameras):
        m8 = masks[c].astype(np.uint8)
        if m8.shape != (cam.height, cam.width):
            m8 = np.asarray(cv2.resize(m8, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST), dtype=np.uint8)
        foreground[cam.name] = m8 > 0
    used = {cam.name for c, cam in enumerate(rig.cameras) if carving.used & (1 << c)}
    views = frame_views(people, lookup.grid, rig, frames, foreground, used, config)
    t5 = time.perf_counter()
    timings = {
        "background": 1e3 * (t1 - t0),
        "carve": 1e3 * (t2 - t1),
        "people": 1e3 * (t3 - t2),
        "update": 1e3 * (t4 - t3),
        "views": 1e3 * (t5 - t4),
        "total": 1e3 * (t5 - t0),
        "total_cpu": 1e3 * (time.thread_time() - c0),
    }
    return FramePreprocess(
        index=int(index),
        people=tuple(p.detection for p in people),
        views=tuple(views),
        foreground=foreground,
        timings_ms=timings,
        cameras_used=tuple(n for n in rig.names if n in used),
    )


def preprocess_chunk(
    read_frame: ReadFrame,
    rig: Rig,
    indices: Sequence[int],
    all_indices: Sequence[int],
    config: PreprocessConfig,
    backgrounds: Mapping[str, Sequence[NDArray]] | None = None,
    *,
    progress: Callable[[int], None] | None = None,
) -> list[FramePreprocess]:
    """Pre-process a contiguous chunk of frames.

    Parameters
    ----------
    read_frame : callable ``(camera, index) -> (H, W, 3) uint8 BGR image``
    rig : Rig
    indices : sequence of int
        The chunk: a contiguous run of ``all_indices`` (normally one of :func:`chunk_bounds`).
    all_indices : sequence of int
        Every frame index of the sequence, increasing.
    config : PreprocessConfig
    backgrounds : mapping of camera name to images, optional
        Empty-scene frames (full size) per camera; cameras without any are seeded by the median.
    progress : callable, optional
        Called with 1 after each frame.

    Returns
    -------
    list of FramePreprocess
        One per index of the chunk, in order. See the module docstring for what a result depends on.

    Raises
    ------
    ValueError
        If ``indices`` is not a contiguous run of ``all_indices``, the rig has fewer cameras than
        ``carve_min_votes``, a frame has the wrong size, or ``backgrounds`` names unknown cameras.
    """
    idx = _check_inputs(rig, all_indices, config, backgrounds)
    chunk = [int(i) for i in indices]
    if not chunk:
        return []
    try:
        start = idx.index(chunk[0])
    except ValueError:
        raise ValueError(f"chunk starts at frame {chunk[0]}, which is not in all_indices") from None
    if idx[start : start + len(chunk)] != chunk:
        raise ValueError(f"indices must be a contiguous run of all_indices (frames {chunk[0]}..{chunk[-1]} are not)")
    t0 = time.perf_counter()
    lookup = lookup_for(rig, config)
    t1 = time.perf_counter()
    models = start_models(read_frame, rig, lookup, idx, start, config, backgrounds)
    warm_ms = 1e3 * (time.perf_counter() - t1)
    grid_ms = 1e3 * (t1 - t0)
    out = []
    for k, i in enumerate(chunk):
        frames = {cam: _read(read_frame, rig, cam, i) for cam in rig.names}
        res = process_frame(models, lookup, rig, frames, i, config)
        if k == 0:
            res.timings_ms["warmup"] = warm_ms
            res.timings_ms["grid"] = grid_ms
        out.append(res)
        if progress is not None:
            progress(1)
    return out


class Preprocessor:
    """Frame-by-frame pre-processing of one sequence; the same results as :func:`preprocess_chunk`.

    Frames must come in order within each chunk of :func:`chunk_bounds`; the models restart at
    every chunk's first frame, exactly as :func:`preprocess_chunk` would for that chunk.

    Parameters
    ----------
    read_frame, rig, all_indices, config, backgrounds
        As for :func:`preprocess_chunk`.
    """

    def __init__(
        self,
        read_frame: ReadFrame,
        rig: Rig,
        all_indices: Sequence[int],
        config: PreprocessConfig,
        backgrounds: Mapping[str, Sequence[NDArray]] | None = None,
    ) -> None:
        self.read_frame = read_frame
        self.rig = rig
        self.config = config
        self.backgrounds = backgrounds
        self.all_indices = _check_inputs(rig, all_indices, config, backgrounds)
        self._position = {i: p for p, i in enumerate(self.all_indices)}
        self._models: dict[str, CameraBackground] | None = None
        self._last: int | None = None

    def process(self, index: int) -> FramePreprocess:
        """Pre-process the frame ``index``: the first frame of a chunk, or the one after the last processed."""
        if index not in self._position:
            raise ValueError(f"frame {index} is not in the sequence")
        pos = self._position[index]
        lookup = lookup_for(self.rig, self.config)
        warm_ms = None
        if pos % self.config.chunk_frames == 0:
            t0 = time.perf_counter()
            self._models = start_models(
                self.read_frame, self.rig, lookup, self.all_indices, pos, self.config, self.backgrounds
            )
            warm_ms = 1e3 * (time.perf_counter() - t0)
        if self._models is None or (warm_ms is None and self._last != pos - 1):
            raise ValueError(
                f"frame {index} must follow the previous frame of its chunk; start chunks at multiples of "
                f"chunk_frames = {self.config.chunk_frames}"
            )
        frames = {cam: _read(self.read_frame, self.rig, cam, index) for cam in self.rig.names}
        res = process_frame(self._models, lookup, self.rig, frames, index, self.config)
        if warm_ms is not None:
            res.timings_ms["warmup"] = warm_ms
        self._last = pos
        return res
