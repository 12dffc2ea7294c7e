"""``posetrellis bench scale``: throughput of the job pipeline with 1, 2, ... worker processes.

The procedure: :mod:`services.bench.scale`.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from services.cli.errors import CliError
from services.cli.options import counts
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "scale",
        help="job throughput with 1 and 2 worker processes, queue overhead, and a model of many workers",
        description=(
            "Run the single-frame job on one sequence: directly (no queue), then through the job pipeline with each "
            "number of local worker processes in --workers, and print triplets per second, parallel efficiency, "
            "the queue's overhead per frame and per task, and the wall time the measured task times predict for "
            "many workers (first-come first-served chunks, then the serial trajectory stage). Uses the configured "
            "broker and database (POSETRELLIS_BROKER_URL / POSETRELLIS_DATABASE_URL), or the embedded default in a "
            "temporary POSETRELLIS_HOME."
        ),
    )
    p.add_argument("--data", required=True, help="a sequence, or a folder of sequences (the first is used)")
    p.add_argument("--workers", default="1,2", help="comma-separated numbers of worker processes (default 1,2)")
    p.add_argument("--chunk-size", type=int, default=25)
    p.add_argument("--simulate", default="1,2,4,8,16,32,64", help="worker counts for the model")
    p.add_argument("--batch", type=int, default=12, help="jobs in the modelled benchmark submission (default 12)")
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    p.set_defaults(handler=_bench_scale)


def pick_sequence(data: str) -> Path:
    root = Path(data)
    if not root.exists():
        raise CliError(f"--data {data}: no such file or folder")
    if root.is_file() or (root / "calibration.json").is_file():
        return root
    subs = sorted(p for p in root.iterdir() if (p / "calibration.json").is_file())
    if not subs:
        raise CliError(f"--data {data}: no sequence (a folder with calibration.json) in it")
    return subs[0]


@contextlib.contextmanager
def _local_workers(settings: Any, n: int) -> Iterator[None]:
    from services.cli.jobs import start_local_workers, stop_local_workers, wait_ready

    proc, log = start_local_workers(settings, n)
    try:
        wait_ready(proc, log)
        yield
    finally:
        stop_local_workers(proc)


def _bench_scale(args: argparse.Namespace) -> int:
    from services.bench.scale import JobFailed, bench_scale

    workers = counts(args.workers, "--workers")
    simulate = counts(args.simulate, "--simulate")
    seq_path = pick_sequence(args.data)
    try:
        report = bench_scale(seq_path, workers, simulate, _local_workers, chunk_size=args.chunk_size, batch=args.batch)
    except JobFailed as exc:
        raise CliError(str(exc)) from None
    return emit(report, args.json)
