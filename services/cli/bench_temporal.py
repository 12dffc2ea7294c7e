"""``posetrellis bench temporal``: the temporal configurations against single frames on whole sequences.

The procedure and what it measures: :mod:`services.bench.temporal`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "temporal",
        help="single, s-det and s-det-pred side by side: errors on-line and smoothed, misses, seconds per triplet",
        description=(
            "Run stage 1 once per sequence (every verified hypothesis kept) and the stage 2 of each configuration on "
            "the same observations; print per configuration the on-line and smoothed errors (mean, std, median, "
            "90th percentile), answered, missed and false answers, seconds per triplet and stage-2 milliseconds per "
            "frame. --sweep adds rows with one temporal parameter changed: choose parameters on training sequences "
            "only (the report says what kind of data it ran on)."
        ),
    )
    p.add_argument("--data", required=True, metavar="DIR", help="a sequence or a folder of sequences with ground truth")
    p.add_argument("--library", required=True, metavar="DIR", help="exemplar library")
    p.add_argument(
        "--configs", default="single,s-det,s-det-pred", help="comma-separated configurations (default: all three)"
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one temporal parameter (TemporalConfig; VALUE is JSON); repeatable",
    )
    p.add_argument(
        "--sweep",
        metavar="KEY=V1,V2",
        action="append",
        default=[],
        help="extra rows of the last temporal configuration with KEY set to each value; repeatable",
    )
    p.add_argument("--frames", type=int, default=None, help="only the first N frames of each sequence (default all)")
    p.add_argument("--likelihoods", metavar="FILE", help="a likelihoods fit other than the packaged one")
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(handler=_bench)


def _sweep(items: list[str]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise CliError(f"--sweep expects KEY=V1,V2, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = [json.loads(x) for x in v.split(",") if x.strip()]
        except json.JSONDecodeError:
            raise CliError(f"--sweep {k}: values must be JSON numbers, got {v!r}") from None
    return out


def _bench(args: argparse.Namespace) -> int:
    from services.bench.temporal import bench_temporal

    if args.frames is not None and args.frames < 2:
        raise CliError("--frames must be at least 2")
    report = bench_temporal(
        sequence_paths(args.data),
        args.library,
        configs=[c.strip() for c in args.configs.split(",") if c.strip()],
        temporal=parse_sets(args.set),
        sweep=_sweep(args.sweep),
        frames=args.frames,
        progress=not args.no_progress,
        data=args.data,
        likelihoods=args.likelihoods,
    )
    return emit(report, args.json)
