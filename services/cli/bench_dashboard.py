"""``posetrellis bench dashboard``: the dashboard's job page load time in chromium, for a synthetic job.

The procedure: :mod:`services.bench.dashboard`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "dashboard",
        help="ms until the dashboard's job page shows its summary, plot and overlay, for a 600-frame job",
        description=(
            "Store a synthetic succeeded job of --frames frames on the configured database (POSETRELLIS_DATABASE_URL), "
            "start 'posetrellis serve' on 127.0.0.1, open the job's page --loads times in chromium (Playwright, the "
            "dev extra) and print the median ms until its summary, plot and 3D view are drawn and until its first "
            "overlay image is shown, with the first load's figures apart."
        ),
    )
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--loads", type=int, default=6)
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    p.set_defaults(handler=_bench_dashboard)


def _bench_dashboard(args: argparse.Namespace) -> int:
    from services.bench.dashboard import bench_dashboard
    from services.settings import get_settings

    try:
        report = bench_dashboard(get_settings(), args.frames, args.loads)
    except (ValueError, RuntimeError) as exc:
        raise CliError(str(exc)) from None
    return emit(report, args.json)
