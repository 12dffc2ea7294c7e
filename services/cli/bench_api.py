"""``posetrellis bench api``: the HTTP API under a bounded loopback load, and upload throughput.

The procedure: :mod:`services.bench.api`.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.errors import CliError
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "api",
        help="requests/s and p50/p99 of GET /v1/jobs/{id} on loopback, and MB/s of a 100 MB upload",
        description=(
            "Start 'posetrellis serve' on 127.0.0.1 (the configured database and broker, POSETRELLIS_DATABASE_URL / "
            "POSETRELLIS_BROKER_URL), send --requests GET /v1/jobs/{id} from --concurrency clients and print "
            "requests per second with p50 and p99 latency, then upload one sequence of about --upload-mb MB of noise "
            "frames and print its MB/s (validation included)."
        ),
    )
    p.add_argument("--requests", type=int, default=2000)
    p.add_argument("--concurrency", type=int, default=8)
    p.add_argument("--upload-mb", type=float, default=100.0)
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    p.set_defaults(handler=_bench_api)


def _bench_api(args: argparse.Namespace) -> int:
    from services.bench.api import bench_api
    from services.settings import get_settings

    try:
        report = bench_api(get_settings(), args.requests, args.concurrency, args.upload_mb)
    except RuntimeError as exc:
        raise CliError(str(exc)) from None
    return emit(report, args.json)
