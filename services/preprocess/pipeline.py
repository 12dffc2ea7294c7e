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

1. seed: the camera's ``background/`` frames if it has any, else the empty scene estimated from
   ``seed_median_frames`` frames spread evenly over the *whole* sequence (``all_indices``; the
   per-pixel median, then again without the people found in those frames:
   :mod:`~services.preprocess.empty_scene`), the same for every chunk (:func:`empty_scene`);
2. warm-up: the ``warmup_frames`` frames of ``all_indices`` just before the chunk's first frame
   (fewer at the start of the sequence);
3. the chunk's frames in order.

So a frame's result depends only on the sequence, the configuration and where its chunk starts.
With the chunks of :func:`chunk_bounds` (``chunk_frames`` consecutive frames), it is the same
whichever worker runs which chunk in whatever order; :class:`Preprocessor` does the same thing
frame by frame (it restarts the models at each chunk start) and gives identical results.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from typing import Protocol, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig
from services.preprocess.background import CameraBackground, Image, to_processing
from services.preprocess.config import PreprocessConfig
from services.preprocess.detect import detect_people, person_pixels
from services.preprocess.empty_scene import estimate_empty_scene, sample_positions
from services.preprocess.grid import VoxelLookup, lookup_arrays, lookup_from_arrays, make_grid, voxel_lookup
from services.preprocess.results import FramePreprocess
from services.preprocess.views import frame_views

ReadFrame = Callable[[str, int], NDArray[np.uint8]]
_T = TypeVar("_T")

_LOOKUPS: OrderedDict[str, VoxelLookup] = OrderedDict()
_LOOKUPS_LOCK = threading.Lock()
_LOOKUPS_MAX = 4
_ESTIMATES: OrderedDict[str, list[Image | None]] = OrderedDict()
_ESTIMATES_LOCK = threading.Lock()
_ESTIMATES_MAX = 4


class ArrayStore(Protocol):
    """Where a process finds what another process made already (a folder of files: the workers use
    :class:`services.io.warm_cache.ArrayCache`): named arrays under a ``kind`` and a ``key`` that is a digest
    of everything they depend on."""

    def get_or_make(
        self, kind: str, key: str, make: Callable[[], dict[str, NDArray[np.generic]]]
    ) -> dict[str, NDArray[np.generic]]:
        """The arrays kept under ``kind`` and ``key``, else ``make()``'s, kept there for the next process."""
        ...


_STORE: ArrayStore | None = None


def use_store(store: ArrayStore | None) -> ArrayStore | None:
    """Keep voxel lookups and empty-scene estimates in ``store`` as well as in this process (None: only here).

    :func:`lookup_for` and :func:`empty_scene` look there before they make one, and put what they make
    there: the next process (a worker's pool, the next job on the same rig or sequence) loads it instead of
    making it again. What is loaded is what would have been made (the key covers every input). Returns the
    store used before."""
    global _STORE
    previous, _STORE = _STORE, store
    return previous


def _digest(text: str) -> str:
    return hashlib.blake2b(text.encode(), digest_size=20).hexdigest()


def _kept(
    kind: str,
    key: str,
    make: Callable[[], _T],
    to_arrays: Callable[[_T], dict[str, NDArray[np.generic]]],
    from_arrays: Callable[[Mapping[str, NDArray[np.generic]]], _T],
) -> _T:
    """``make()``, or what the store keeps under ``kind`` and ``key`` (see :func:`use_store`)."""
    store = _STORE
    if store is None:
        return make()
    made: list[_T] = []

    def build() -> dict[str, NDArray[np.generic]]:
        made.append(make())
        return to_arrays(made[0])

    arrays = store.get_or_make(kind, key, build)
    if made:
        return made[0]
    try:
        return from_arrays(arrays)
    except ValueError:
        return make()  # kept by other code than this (the store's key names the code): made again here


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

    def make() -> VoxelLookup:
        return voxel_lookup(make_grid(rig, config), rig, config.bgs_scale, config.carve_block)

    lookup = _kept("lookup", _digest(key), make, lookup_arrays, lookup_from_arrays)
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


def _estimate_key(
    rig: Rig, config: PreprocessConfig, samples: Sequence[NDArray[np.uint8]], own: Mapping[int, Sequence[Image]]
) -> str:
    """A digest of everything an estimate depends on: the rig, the configuration, the images."""
    h = hashlib.blake2b(digest_size=20)
    # every parameter but the chunk size, which only says where chunks start (the estimate is the same for all)
    params = {k: v for k, v in config.to_dict().items() if k != "chunk_frames"}
    h.update(json.dumps([rig.to_dict()["cameras"], params], sort_keys=True).encode())
    for c, stack in enumerate(samples):
        h.update(f"samples {c} {stack.shape}".encode())
        h.update(np.ascontiguousarray(stack).tobytes())
    for c in sorted(own):
        for img in own[c]:
            h.update(f"own {c} {img.shape}".encode())
            h.update(np.ascontiguousarray(img).tobytes())
    return h.hexdigest()


def _estimate_arrays(estimate: Sequence[Image | None]) -> dict[str, NDArray[np.generic]]:
    return {f"camera{c}": img for c, img in enumerate(estimate) if img is not None}


def _estimate_from_arrays(
    arrays: Mapping[str, NDArray[np.generic]], samples: Sequence[NDArray[np.uint8]], own: Mapping[int, Sequence[Image]]
) -> list[Image | None]:
    """The estimate of :func:`_estimate_arrays`: an image for each camera without its own frames."""
    out: list[Image | None] = []
    for c, stack in enumerate(samples):
        if c in own:
            out.append(None)
            continue
        img = np.asarray(arrays.get(f"camera{c}"))
        if img.dtype != np.uint8 or img.shape != stack.shape[1:]:
            raise ValueError(f"the stored empty scene of camera {c} is {img.dtype} {img.shape}, not {stack.shape[1:]}")
        out.append(img)
    return out


def empty_scene(
    read_frame: ReadFrame,
    rig: Rig,
    lookup: VoxelLookup,
    all_indices: Sequence[int],
    config: PreprocessConfig,
    backgrounds: Mapping[str, Sequence[NDArray]] | None = None,
) -> dict[str, list[Image]]:
    """Each camera's seed images: its own ``backgrounds`` (processing resolution), else the estimate.

    The estimate (:func:`~services.preprocess.empty_scene.estimate_empty_scene`) is made from the
    ``seed_median_frames`` frames of :func:`~services.preprocess.empty_scene.sample_positions` over
    the whole of ``all_indices``, so every chunk of a sequence gets the same one. It is memoised in
    this process under a digest of those frames, the rig and the configuration (a worker that runs
    several chunks of a job makes it once); a recomputation gives the same images. Cameras get an
    empty list when there is neither (``seed_median_frames`` = 0).
    """
    idx = list(all_indices)
    own = {
        c: [to_processing(np.asarray(im), lookup.shapes[c]) for im in backgrounds.get(cam.name, [])]
        for c, cam in enumerate(rig.cameras)
        if backgrounds and len(backgrounds.get(cam.name, []))
    }
    out = {cam.name: own.get(c, []) for c, cam in enumerate(rig.cameras)}
    positions = sample_positions(len(idx), config.seed_median_frames)
    if len(own) == len(rig) or not positions:
        return out
    samples = [
        np.stack([to_processing(_read(read_frame, rig, cam.name, idx[p]), lookup.shapes[c]) for p in positions])
        for c, cam in enumerate(rig.cameras)
    ]
    key = _estimate_key(rig, config, samples, own)
    with _ESTIMATES_LOCK:
        estimate = _ESTIMATES.get(key)
        if estimate is not None:
            _ESTIMATES.move_to_end(key)
    if estimate is None:
        estimate = _kept(
            "empty_scene",
            key,
            lambda: estimate_empty_scene(samples, lookup, config, own),
            _estimate_arrays,
            lambda arrays: _estimate_from_arrays(arrays, samples, own),
        )
        with _ESTIMATES_LOCK:
            _ESTIMATES[key] = estimate
            while len(_ESTIMATES) > _ESTIMATES_MAX:
                _ESTIMATES.popitem(last=False)
    for c, cam in enumerate(rig.cameras):
        img = estimate[c]
        if c not in own and img is not None:
            out[cam.name] = [img]
    return out


def prepare(
    read_frame: ReadFrame,
    rig: Rig,
    all_indices: Sequence[int],
    config: PreprocessConfig,
    backgrounds: Mapping[str, Sequence[NDArray]] | None = None,
) -> None:
    """Make what every chunk of a sequence needs first and this process memoises: the voxel lookup
    (:func:`lookup_for`) and the empty-scene seeds (:func:`empty_scene`). A worker calls it before its
    pool forks, so that the pool processes inherit both instead of each making them on its first chunk."""
    idx = _check_inputs(rig, all_indices, config, backgrounds)
    empty_scene(read_frame, rig, lookup_for(rig, config), idx, config, backgrounds)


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
    seeds = empty_scene(read_frame, rig, lookup, idx, config, backgrounds)
    warm = idx[max(0, start - config.warmup_frames) : start]
    for c, cam in enumerate(rig.cameras):
        model = CameraBackground(config, lookup.shapes[c])
        model.seed(seeds[cam.name])
        for i in warm:
            model.learn(_read(read_frame, rig, cam.name, i))
        models[cam.name] = model
    return models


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
    det = detect_people([models[cam.name] for cam in rig.cameras], lookup, [frames[n] for n in rig.names], config)
    masks, carving, people = det.masks, det.carving, det.people
    t3 = time.perf_counter()
    timings = dict(det.timings_ms)
    protect = person_pixels(lookup, people, config.selective_update_dilate_px)
    for c, cam in enumerate(rig.cameras):
        models[cam.name].update(det.prepared[c], protect[c], failed=det.failed[c])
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
    timings.update(
        {
            "update": 1e3 * (t4 - t3),
            "views": 1e3 * (t5 - t4),
            "total": 1e3 * (t5 - t0),
            "total_cpu": 1e3 * (time.thread_time() - c0),
        }
    )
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
        Empty-scene frames (full size) per camera; cameras without any are seeded with the
        empty scene estimated from the sequence (:func:`empty_scene`).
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
