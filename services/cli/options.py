"""Options several commands share: ``--data`` folders of sequences, ``--set KEY=VALUE`` overrides, number lists."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from services.cli.errors import CliError


def sequence_paths(data: str) -> list[Path]:
    """A sequence (a folder with ``calibration.json``, or an archive), or the sequences in a folder."""
    path = Path(data)
    if not path.exists():
        raise CliError(f"--data {data}: no such file or directory")
    if path.is_file() or (path / "calibration.json").is_file():
        return [path]
    found = sorted(p for p in path.iterdir() if not p.name.startswith(".") and (p / "calibration.json").is_file())
    if not found:
        raise CliError(f"--data {data}: holds no sequence (a folder with calibration.json)")
    return found


def parse_sets(items: list[str], into: dict[str, Any] | None = None) -> dict[str, Any]:
    """``--set KEY=VALUE`` items as a dict (VALUE parsed as JSON, else kept as a string)."""
    out = dict(into or {})
    for item in items:
        if "=" not in item:
            raise CliError(f"--set expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def dotted_overrides(items: list[str]) -> dict[str, Any]:
    """``--set SECTION.KEY=VALUE`` items as a job configuration's nested overrides
    (``preprocess.bgs_scale=0.25`` -> ``{"preprocess": {"bgs_scale": 0.25}}``; a KEY without a section, such
    as ``keep_candidates=50``, is a top-level one). The sections and keys are checked by
    :func:`services.pipeline.config.job_config`, which names a wrong one."""
    out: dict[str, Any] = {}
    for key, value in parse_sets(items).items():
        section, dot, name = key.partition(".")
        if not section or (dot and not name):
            raise CliError(f"--set expects SECTION.KEY=VALUE (for example preprocess.bgs_scale=0.25), got {key!r}")
        if not dot:
            out[section] = value
        elif not isinstance(out.setdefault(section, {}), dict):
            raise CliError(f"--set sets {section!r} both whole and by its keys")
        else:
            out[section][name] = value
    return out


def counts(text: str, what: str) -> list[int]:
    """Comma-separated whole numbers of at least 1 (``--workers 1,2``), refused with a line naming ``what``."""
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"{what} must be comma-separated whole numbers, got {text!r}") from None
    if not out or min(out) < 1:
        raise CliError(f"{what} must be whole numbers of at least 1, got {text!r}")
    return out
