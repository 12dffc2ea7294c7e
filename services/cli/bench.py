"""``posetrellis bench``: benchmark commands that print figures (speed, accuracy)."""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.report import emit


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks that print figures")
    bsub = p.add_subparsers(dest="bench_command", metavar="BENCH", parser_class=type(p))
    bsub.required = True
    _register_render(bsub)
    for module in _extra_benchmarks():
        module.register_bench(bsub)


def _extra_benchmarks() -> list[Any]:
    """Benchmarks of the pipeline stages, each a module with ``register_bench(bench_subparsers)``."""
    from services.cli import (
        bench_api,
        bench_dashboard,
        bench_evidence,
        bench_hypotheses,
        bench_motion,
        bench_papf,
        bench_preprocess,
        bench_pruning,
        bench_recovery,
        bench_scale,
        bench_table,
        bench_temporal,
        bench_trellis,
        bench_verify,
    )

    return [
        bench_preprocess,
        bench_hypotheses,
        bench_pruning,
        bench_verify,
        bench_evidence,
        bench_scale,
        bench_recovery,
        bench_trellis,
        bench_motion,
        bench_temporal,
        bench_api,
        bench_dashboard,
        bench_papf,
        bench_table,
    ]


def _register_render(bsub: Any) -> None:
    r = bsub.add_parser(
        "render",
        help="model rendering speed: silhouettes per second on one core",
        description=(
            "Render the 13-DOF superquadric model in random plausible poses and print silhouettes per second "
            "on one core: perspective at 640x480 (default rig, person in the middle of the floor) and "
            "orthographic at exemplar sizes; also label masks with edges, and collision checks per second."
        ),
    )
    r.add_argument("--seconds", type=float, default=2.0, help="time spent on each measurement (default 2)")
    r.add_argument("--seed", type=int, default=0, help="random seed of the poses (default 0)")
    r.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")
    r.set_defaults(handler=_bench_render)


def _bench_render(args: argparse.Namespace) -> int:
    from services.bench.render import bench_render

    if not args.seconds > 0:
        raise CliError(f"--seconds must be positive, got {args.seconds}")
    return emit(bench_render(args.seconds, args.seed), args.json)
