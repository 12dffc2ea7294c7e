"""Reading a motion-capture clip of either supported kind, by its file's suffix.

The readers (:mod:`services.motion.bvh`, :mod:`services.motion.asf_amc`) both build on
:mod:`services.motion.skeleton`; this module sits above the three, so that none imports another
in a cycle.
"""

from __future__ import annotations

import os
from pathlib import Path

from services.motion.asf_amc import find_asf, read_asf_amc
from services.motion.bvh import read_bvh
from services.motion.skeleton import MocapClip

MOCAP_SUFFIXES = (".bvh", ".amc")
"""Suffixes of the files :func:`load_clip` reads (an ``.amc`` with its ``.asf`` skeleton)."""


def load_clip(path: str | os.PathLike[str]) -> MocapClip:
    """Read a BVH file, or an AMC file with its ASF skeleton, as a :class:`MocapClip`.

    For ``NN_MM.amc`` the skeleton is ``NN.asf`` beside it, else ``NN_MM.asf``, else the only
    ``.asf`` in the folder.

    Raises
    ------
    ValueError
        If the file is of another kind or cannot be parsed (the message names the file).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        return read_bvh(p)
    if suffix == ".amc":
        return read_asf_amc(find_asf(p), p)
    raise ValueError(f"{p}: not a motion-capture file (expected .bvh, or .amc with its .asf)")
