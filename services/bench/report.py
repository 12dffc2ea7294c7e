"""What a benchmark returns: the lines it prints and the document its ``--json`` option writes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, eq=False)
class BenchReport:
    """The figures of one benchmark run.

    Attributes
    ----------
    lines : tuple of str
        The table and notes, one printed line each.
    document : dict
        The same figures (and the configuration) as a JSON document.
    """

    lines: tuple[str, ...]
    document: dict[str, Any]
