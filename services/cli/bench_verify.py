"""``posetrellis bench verify``: single-frame recovery after multi-view verification (detections only).

The procedure and what it measures: :mod:`services.bench.verify`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.options import parse_sets, sequence_paths
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "verify",
        help="verification: top-1 and best-of-top-10 errors, verifications per second, clustering speed-up",
        description=(
            "Run pre-processing, hypothesis generation and multi-view verification (detections only) on sequences "
            "with ground truth and print the single-frame top-1 error before and after verification, the "
            "best-of-top-10 error, verifications per second on one core and the hypothesis-clustering speed-up "
            "and what it costs."
        ),
    )
    p.add_argument(
        "--data", required=True, metavar="DIR", help="a sequence or a folder of sequences with groundtruth.json"
    )
    p.add_argument("--library", required=True, metavar="DIR", help="exemplar library")
    p.add_argument("--likelihoods", metavar="FILE", help="fitted likelihoods (default: the packaged fit)")
    p.add_argument("--frames", type=int, default=30, help="frames per sequence (from the first; default 30)")
    p.add_argument("--stride", type=int, default=3, help="evaluate every STRIDE-th of them (default 3)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override one VerifyConfig parameter (VALUE is JSON, else a string); repeatable",
    )
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    from services.bench.verify import bench_verify

    if args.frames < 1 or args.stride < 1:
        raise CliError("--frames and --stride must be at least 1")
    overrides = parse_sets(args.set)
    report = bench_verify(
        sequence_paths(args.data),
        args.library,
        likelihoods=args.likelihoods,
        frames=args.frames,
        stride=args.stride,
        overrides=overrides,
        progress=not args.no_progress,
        data=args.data,
    )
    return emit(report, args.json)
