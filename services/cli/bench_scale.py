"""``posetrellis bench scale``: throughput of the job pipeline with 1, 2, ... worker processes.

The procedure: :mod:`services.bench.scale`.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any

from services.cli.errors import CliError
from services.cli.options import counts, sequence_paths
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "scale",
        help="a benchmark submission's throughput with 1 and 2 worker processes, queue overhead, a model of many",
        description=(
            "Run a benchmark submission of --batch single-frame jobs (the sequences in --data, repeated as needed) "
            "through the job pipeline with each number of local worker processes in --workers, and one sequence "
            "directly (no queue); print triplets per second, parallel efficiency and occupancy (task compute over "
            "wall time x processes), the queue's overhead per triplet and per task, and what the measured task "
            "times predict for many workers: one job, and the submission with one trajectory worker and with one "
            "trajectory queue consumer per sequence (and from how many workers on the single trajectory worker is "
            "the limit). Uses the configured broker and database (POSETRELLIS_BROKER_URL / "
            "POSETRELLIS_DATABASE_URL), or the embedded default in a temporary POSETRELLIS_HOME."
        ),
    )
    p.add_argument("--data", required=True, help="a sequence, or a folder of sequences")
    p.add_argument("--workers", default="1,2", help="comma-separated numbers of worker processes (default 1,2)")
    p.add_argument("--chunk-size", type=int, default=25)
    p.add_argument("--simulate", default="1,2,4,8,16,32,64", help="worker counts for the model")
    p.add_argument("--batch", type=int, default=12, help="jobs in the benchmark submission (default 12)")
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    p.add_argument(
        "--timeline",
        metavar="FILE",
        help="also write each measurement's timeline to FILE (JSON: every task's process, start, end and CPU "
        "seconds from the enqueueing, and each process's busy time and idle gaps)",
    )
    p.set_defaults(handler=_bench_scale)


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
    if args.batch < 1 or args.chunk_size < 1:
        raise CliError(f"--batch and --chunk-size must be at least 1, got {args.batch} and {args.chunk_size}")
    seqs = sequence_paths(args.data)
    try:
        report = bench_scale(seqs, workers, simulate, _local_workers, chunk_size=args.chunk_size, batch=args.batch)
    except JobFailed as exc:
        raise CliError(str(exc)) from None
    if args.timeline:
        from services.io.files import write_json

        write_json(args.timeline, {"timelines": report.document["timelines"]})
    return emit(report, args.json)
