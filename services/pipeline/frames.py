"""The one frame loop: pre-process frames chunk by chunk, as the job pipeline cuts them, with their ground truth.

Fitting (:mod:`services.pipeline.fitting`) and the benchmarks (:mod:`services.bench`) walk sequences
this way; the job pipeline's own stages (:func:`services.pipeline.stages.detect_chunk`) pre-process
the same chunks of :func:`services.preprocess.chunk_bounds`, so a frame seen here is the frame a job sees.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterator, Mapping
from collections.abc import Sequence as Indices
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Rig
from services.io.sequence import Sequence
from services.preprocess import FramePreprocess, PreprocessConfig, chunk_bounds, preprocess_chunk

FloatArray = NDArray[np.float64]
ReadFrame = Callable[[str, int], NDArray[np.uint8]]
Truth = Callable[[int], Mapping[int, FloatArray]]


@dataclass(frozen=True, eq=False)
class TruthFrame:
    """One pre-processed frame and what the ground truth says of it.

    Attributes
    ----------
    preprocess : FramePreprocess
    truth : mapping of true person id to (8, 3) float array, metres, world frame, or None
        The true joints (root first) of each person in the frame; None when the sequence has no
        ground truth, empty when it has none for this frame.
    """

    preprocess: FramePreprocess
    truth: Mapping[int, FloatArray] | None

    @property
    def index(self) -> int:
        """The frame index."""
        return self.preprocess.index


def sequence_backgrounds(seq: Sequence) -> dict[str, Any] | None:
    """The sequence's empty-scene frames per camera, or None when it has none (the models seed from an estimate)."""
    bgs = {c: seq.background_frames(c) for c in seq.cameras}
    return bgs if any(bgs.values()) else None


def preprocessed_frames(
    read_frame: ReadFrame,
    rig: Rig,
    indices: Indices[int],
    config: PreprocessConfig,
    *,
    all_indices: Indices[int] | None = None,
    backgrounds: Mapping[str, Indices[NDArray[np.uint8]]] | None = None,
    truth: Truth | None = None,
    keep: Collection[int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> Iterator[TruthFrame]:
    """Pre-process ``indices`` chunk by chunk (:func:`~services.preprocess.chunk_bounds`) and yield the frames.

    Parameters
    ----------
    read_frame : callable ``(camera, index) -> (H, W, 3) uint8 BGR image``
    rig : Rig
    indices : sequence of int
        The frames to walk, a contiguous run of ``all_indices`` from its start (usually its first N).
    config : PreprocessConfig
    all_indices : sequence of int, optional
        Every frame index of the sequence (default ``indices``): the background models seed from it.
    backgrounds : mapping of camera name to images, optional
        As for :func:`~services.preprocess.preprocess_chunk`.
    truth : callable ``index -> {person id: (8, 3) joints}``, optional
        The ground truth's look-up (e.g. :meth:`services.io.sequence.GroundTruth.people`).
    keep : collection of int, optional
        Yield only these frames (default all); a chunk holding none of them is not pre-processed,
        which changes nothing for the others (each chunk starts its models afresh).
    progress : callable, optional
        Called with 1 after each pre-processed frame, and with a skipped chunk's length.

    Yields
    ------
    TruthFrame
        In frame order.
    """
    every = list(indices if all_indices is None else all_indices)
    wanted = None if keep is None else {int(i) for i in keep}
    for chunk in chunk_bounds(indices, config):
        if wanted is not None and wanted.isdisjoint(chunk):
            if progress is not None:
                progress(len(chunk))
            continue
        for fp in preprocess_chunk(read_frame, rig, chunk, every, config, backgrounds, progress=progress):
            if wanted is None or fp.index in wanted:
                yield TruthFrame(fp, None if truth is None else truth(fp.index))


def sequence_frames(
    seq: Sequence,
    config: PreprocessConfig,
    indices: Indices[int] | None = None,
    *,
    keep: Collection[int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> Iterator[TruthFrame]:
    """An opened sequence's frames as the job pipeline pre-processes them, with ``groundtruth.json``.

    Parameters
    ----------
    seq : Sequence
    config : PreprocessConfig
    indices : sequence of int, optional
        The first frames of the sequence to walk (default all of them).
    keep, progress
        As for :func:`preprocessed_frames`.
    """
    gt = seq.groundtruth
    yield from preprocessed_frames(
        seq.read_frame,
        seq.rig,
        seq.indices if indices is None else indices,
        config,
        all_indices=seq.indices,
        backgrounds=sequence_backgrounds(seq),
        truth=None if gt is None else gt.people,
        keep=keep,
        progress=progress,
    )
