"""``posetrellis bench pruning``: what each pruning step of a library preset removes, and the coverage of
real poses after it.

The procedure and what it measures: :mod:`services.bench.pruning`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    """Add the ``pruning`` benchmark to the ``bench`` sub-commands."""
    p = bsub.add_parser(
        "pruning",
        help="library pruning: poses each rule and the learned model remove, coverage of real poses within 10 cm",
        description=(
            "Count, per elevation set, the poses each pruning step of the preset removes (the body model's rules, "
            "each anatomical rule, the learned plausibility model, then self-collision), and measure on every frame "
            "of the training and of the benchmark clips the Eq. 8 distance to the nearest library pose (exact), "
            "after the pruning and, on every --baseline-stride-th frame, before it."
        ),
    )
    p.add_argument("--data", required=True, metavar="DIR", help="the data folder holding mocap/")
    p.add_argument("--preset", choices=("tiny", "default", "paper"), default="paper", help="(default paper)")
    p.add_argument(
        "--baseline-stride",
        type=int,
        default=4,
        help="coverage before the pruning on every N-th frame (it searches every arm state; 0: skip; default 4)",
    )
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    p.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    from services.bench.pruning import bench_pruning
    from services.hypotheses.library import preset

    if args.baseline_stride < 0:
        raise CliError("--baseline-stride must be 0 or more")
    try:
        report = bench_pruning(args.data, preset(args.preset), baseline_stride=args.baseline_stride)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return emit(report, args.json)
