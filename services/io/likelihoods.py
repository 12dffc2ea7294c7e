"""Reading and writing the fitted likelihoods artifact (``posetrellis fit likelihoods``)."""

from __future__ import annotations

import os
from pathlib import Path

from services.io.files import FormatError, read_json, write_json
from services.verify.likelihood import Likelihoods

DEFAULT_LIKELIHOODS = Path(__file__).resolve().parents[1] / "verify" / "likelihoods.json"
"""The packaged fit (made on the synth ``train`` preset; its ``provenance`` says how)."""


def read_likelihoods(path: str | os.PathLike[str] = DEFAULT_LIKELIHOODS) -> Likelihoods:
    """Read a likelihoods file; :class:`FormatError` names the file and what is wrong."""
    doc = read_json(path)
    try:
        return Likelihoods.from_dict(doc)
    except ValueError as e:
        raise FormatError(f"{path}: {e}") from None


def write_likelihoods(likelihoods: Likelihoods, path: str | os.PathLike[str]) -> Path:
    """Write atomically (temporary name, then rename)."""
    write_json(path, likelihoods.to_dict())
    return Path(path)
