"""Reading and writing the motion model artifact (``posetrellis fit motion``)."""

from __future__ import annotations

import os
from pathlib import Path

from services.io.files import FormatError, read_json, write_json
from services.temporal.motion import MotionModel

DEFAULT_MOTION_MODEL = Path(__file__).resolve().parents[1] / "temporal" / "motion_model.json"
"""The packaged fit (all training clips at the synth default frame rate; its ``provenance`` says how)."""


def read_motion_model(path: str | os.PathLike[str] = DEFAULT_MOTION_MODEL) -> MotionModel:
    """Read a motion model file; :class:`FormatError` names the file and what is wrong."""
    doc = read_json(path)
    try:
        return MotionModel.from_dict(doc)
    except ValueError as e:
        raise FormatError(f"{path}: {e}") from None


def load_motion_model(path: str | os.PathLike[str] | None = None) -> MotionModel:
    """The motion model at ``path``, by default the packaged one (:data:`DEFAULT_MOTION_MODEL`)."""
    return read_motion_model(DEFAULT_MOTION_MODEL if path is None else path)


def write_motion_model(model: MotionModel, path: str | os.PathLike[str]) -> Path:
    """Write atomically (temporary name, then rename)."""
    write_json(path, model.to_dict())
    return Path(path)
