"""``posetrellis bench trellis``: List Viterbi milliseconds per frame.

The procedure: :mod:`services.bench.trellis`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.options import counts
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "trellis",
        help="List Viterbi speed: ms per frame of the N-best recursion on one core",
        description=(
            "Push random trellis frames (detections + predictions nodes, random transitions) through the "
            "List Viterbi recursion and print the CPU and wall milliseconds per frame of the step and of "
            "tracing back all N best trajectories over the window, for each N in --n-best."
        ),
    )
    p.add_argument("--n-best", default="500,50", help="comma-separated N values (default 500,50)")
    p.add_argument("--detections", type=int, default=300, help="detection nodes per frame (default 300)")
    p.add_argument("--predictions", type=int, default=200, help="prediction nodes per frame (default 200)")
    p.add_argument("--frames", type=int, default=100, help="frames per N (default 100)")
    p.add_argument("--window", type=int, default=50, help="frames of back pointers kept (default 50)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.set_defaults(handler=_bench_trellis)


def _bench_trellis(args: argparse.Namespace) -> int:
    from services.bench.trellis import bench_trellis

    n_best = counts(args.n_best, "--n-best")
    if max(n_best) > 32767:
        raise CliError(f"--n-best values must be at most 32767, got {args.n_best!r}")
    if args.frames < 2:
        raise CliError(f"--frames must be at least 2, got {args.frames}")
    if args.window < 1:
        raise CliError(f"--window must be at least 1, got {args.window}")
    if args.detections < 0 or args.predictions < 0 or args.detections + args.predictions < 1:
        raise CliError("--detections and --predictions must be non-negative with at least one node in all")
    if args.detections + args.predictions > 32767:
        raise CliError("at most 32767 nodes per frame")
    report = bench_trellis(n_best, args.detections, args.predictions, args.frames, args.window, args.seed)
    return emit(report, args.json)
