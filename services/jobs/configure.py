"""A job's configuration from what a user names: the configuration, overrides, files.

:func:`services.pipeline.config.job_config` builds the configuration from defaults and overrides
(pure); this module reads the files a user points at (the exemplar library, to record its content
hash; a likelihoods fit) and calls it. The CLI and the API both come through here.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from services.io.likelihoods import read_likelihoods
from services.io.motion_model import load_motion_model
from services.pipeline.config import LibraryRef, PipelineConfig, job_config


def library_ref(path: str | os.PathLike[str]) -> LibraryRef:
    """The reference a job stores for a library folder: its absolute path and content hash.

    Raises
    ------
    FormatError, OSError
        If the folder is not a readable library.
    """
    from services.hypotheses import load_library

    lib = load_library(path)
    return LibraryRef(str(Path(path).resolve()), lib.content_hash)


def resolve_config(
    name: str,
    overrides: Mapping[str, Any] | None = None,
    *,
    seed: int | None = None,
    chunk_size: int | None = None,
    library: str | os.PathLike[str] | LibraryRef | None = None,
    likelihoods: str | os.PathLike[str] | None = None,
    motion: str | os.PathLike[str] | None = None,
) -> PipelineConfig:
    """:func:`~services.pipeline.config.job_config` with the library, likelihoods and motion model read from files
    (``library``: a library folder, read for its content hash, or the reference of a registered one).

    Raises
    ------
    ValueError
        On an invalid configuration (naming the field) or a configuration whose stages are missing.
    FormatError, OSError
        On an unreadable library or likelihoods file.
    """
    config = job_config(
        name,
        overrides,
        seed=seed,
        chunk_size=chunk_size,
        library=library if library is None or isinstance(library, LibraryRef) else library_ref(library),
        likelihoods=None if likelihoods is None else read_likelihoods(likelihoods),
        motion=None if motion is None else load_motion_model(motion),
    )
    config.check_available()
    return config


DEFAULT_CHUNK_FRAMES = 25
"""The chunk size of a job whose chunk size is not chosen (the API's and ``--workers 0``'s default)."""
CHUNKS_PER_PROCESS = 2
"""A job sized to a pool gets about this many chunks per process: one per process left the pool idle
while the slowest chunk ran; more add the background model's warm-up to every chunk."""


def pool_chunk_size(frames: int, processes: int, largest: int = DEFAULT_CHUNK_FRAMES, smallest: int = 5) -> int:
    """Frames per chunk that keep a pool of ``processes`` busy on a sequence of ``frames`` frames.

    About :data:`CHUNKS_PER_PROCESS` chunks per process, between ``smallest`` and ``largest`` frames. The
    chunk size is part of the job's configuration (the background model warms up per chunk) and stored
    with the result, so a job's result depends on the chunk size chosen here, not on the pool that ran it.

    Raises
    ------
    ValueError
        If ``frames`` is negative, ``processes`` is below 1 or ``smallest`` exceeds ``largest``.
    """
    if frames < 0 or processes < 1 or not 1 <= smallest <= largest:
        raise ValueError(
            f"need frames >= 0, processes >= 1 and 1 <= smallest <= largest, got frames={frames}, "
            f"processes={processes}, smallest={smallest}, largest={largest}"
        )
    return max(smallest, min(largest, math.ceil(frames / (CHUNKS_PER_PROCESS * processes))))
