"""``posetrellis bench motion``: speed of the motion model's densities, predictions and root filter.

The procedure: :mod:`services.bench.motion`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "motion",
        help="motion model speed: transition densities, pose predictions, the root's Kalman filter",
        description=(
            "With the packaged motion model, on one core: milliseconds per transition_log_prob between A = B "
            "poses for each of --sizes, per 200 pose predictions (with the anatomy and self-collision checks), "
            "and per Kalman prediction from a 50-frame trajectory."
        ),
    )
    p.add_argument("--sizes", default="100,500,1000", help="comma-separated A = B sizes (default 100,500,1000)")
    p.add_argument("--seconds", type=float, default=1.0, help="time spent on each measurement (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.set_defaults(handler=_bench_motion)


def _bench_motion(args: argparse.Namespace) -> int:
    from services.bench.motion import bench_motion

    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise CliError(f"--sizes must be comma-separated whole numbers, got {args.sizes!r}") from None
    if not sizes or min(sizes) < 1 or not args.seconds > 0:
        raise CliError("--sizes must be whole numbers of at least 1 and --seconds positive")
    return emit(bench_motion(args.seconds, args.seed, sizes), args.json)
