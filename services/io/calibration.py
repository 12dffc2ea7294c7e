"""``calibration.json``: the rig of a sequence.

Format::

    {"fps": 20, "cameras": [{"name": "cam0", "width": 640, "height": 480,
      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist": [k1, k2, p1, p2, k3],
      "R": [[...], [...], [...]], "t": [tx, ty, tz]}]}

``R`` and ``t`` map world to camera (``X_cam = R X_world + t``), metres, world z up, ground at z = 0.
``fps`` may be absent in a rig file given to ``synth --rig``.
"""

from __future__ import annotations

import os

from services.geometry.camera import Rig
from services.io.files import FormatError, read_json, write_json


def read_calibration(path: str | os.PathLike[str], require_fps: bool = True) -> Rig:
    """Read and validate a ``calibration.json``.

    Raises
    ------
    FormatError
        With the file name and the first problem found.
    """
    doc = read_json(path)
    try:
        rig = Rig.from_dict(doc)
    except ValueError as exc:
        raise FormatError(f"{path}: {exc}") from None
    if require_fps and rig.fps is None:
        raise FormatError(f'{path}: "fps" is missing (frames per second of the sequence)')
    return rig


def write_calibration(rig: Rig, path: str | os.PathLike[str]) -> None:
    """Write ``rig`` as ``calibration.json`` (atomically)."""
    write_json(path, rig.to_dict())
