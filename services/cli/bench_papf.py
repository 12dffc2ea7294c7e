"""``posetrellis bench papf``: the particle filter baseline on whole sequences, with its errors on fast torso turns.

The procedure and what it measures: :mod:`services.bench.papf`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "papf",
        help="the PAPF baseline: errors, misses, seconds per triplet, and its errors around large torso turns",
        description=(
            "Run the papf configuration (pre-processing, then the partitioned annealed particle filter per person, "
            "initialised from groundtruth_angles.json) on each sequence; print the on-line errors, answered, missed "
            "and false answers, seconds per triplet, and for each large turn of a true torso (found in "
            "groundtruth_angles.json) the filter's error and torso heading error before, during and after it."
        ),
    )
    p.add_argument("--data", required=True, metavar="DIR", help="a sequence or a folder of sequences (synth output)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one particle filter parameter (PapfConfig; VALUE is JSON); repeatable",
    )
    p.add_argument("--sequences", type=int, default=None, help="only the first N sequences of the folder")
    p.add_argument("--frames", type=int, default=None, help="only the first N frames of each sequence (default all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    from services.bench.papf import bench_papf

    if args.frames is not None and args.frames < 1:
        raise CliError("--frames must be at least 1")
    if args.sequences is not None and args.sequences < 1:
        raise CliError("--sequences must be at least 1")
    paths = sequence_paths(args.data)[: args.sequences or None]
    try:
        report = bench_papf(
            paths,
            papf=parse_sets(args.set),
            frames=args.frames,
            seed=args.seed,
            progress=not args.no_progress,
            data=args.data,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return emit(report, args.json)
