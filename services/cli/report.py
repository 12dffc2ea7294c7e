"""Printing a benchmark's report (its lines) and writing its JSON document, for every ``bench`` command."""

from __future__ import annotations

from services.bench.report import BenchReport


def emit(report: BenchReport, json_path: str | None) -> int:
    """Print a benchmark report's lines and write its document to ``json_path`` if given."""
    for line in report.lines:
        print(line)
    if json_path:
        from services.io.files import write_json

        write_json(json_path, report.document)
    return 0
