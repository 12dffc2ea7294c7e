"""The ``posetrellis`` command line.

Each sub-command lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``handler`` to a function taking the parsed namespace and returning an exit code.
Problems the user can fix raise :class:`CliError` (or ``ValueError`` / ``FileNotFoundError``
from the services), which end the program with exit code 2 and one line on stderr.
"""

from __future__ import annotations

from services.threads import default_single_threaded

default_single_threaded()  # before numpy is first imported; an explicit setting wins

import argparse  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from typing import NoReturn  # noqa: E402

from services.cli import bench, calib, export, fit, importer, inspect, jobs, synth  # noqa: E402
from services.cli import library as library_cli  # noqa: E402
from services.cli.errors import CliError  # noqa: E402


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (also used to render ``--help`` in the docs)."""
    parser = _Parser(
        prog="posetrellis",
        description="Markerless multi-camera 3D upper-body pose estimation (after Hofmann & Gavrila, CVPR 2009).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in (calib, inspect, bench, jobs, synth, library_cli, fit, export, importer):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``posetrellis`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (CliError, ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError) as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"posetrellis {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"posetrellis {args.command}: interrupted", file=sys.stderr)
        return 130
