"""``posetrellis bench recovery``: a job whose worker is killed whole, against the undisturbed job.

The procedure: :mod:`services.bench.recovery`.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
from typing import Any

from services.cli.errors import CliError
from services.cli.options import sequence_paths
from services.cli.report import emit


def register_bench(bsub: Any) -> None:
    p = bsub.add_parser(
        "recovery",
        help="a job whose worker is killed whole against the undisturbed job: wall times, identical results",
        description=(
            "Run the single job on one sequence three times, each on a freshly started local worker: undisturbed; "
            "with its worker (main process and pool) SIGKILLed --kill-after seconds after the job's first chunk is "
            "done (then as soon as it holds a chunk) and a new worker started at once; undisturbed again. Nobody "
            "reconciles but the workers (no beat; "
            "the benchmark only reads the job's status). Prints the three wall times and whether the results are "
            "identical. Uses the configured broker and database (POSETRELLIS_BROKER_URL / POSETRELLIS_DATABASE_URL) "
            "and liveness settings (POSETRELLIS_HEARTBEAT_SECONDS, POSETRELLIS_WORKER_DEAD_SECONDS, "
            "POSETRELLIS_STALL_SECONDS), or the embedded default in a temporary POSETRELLIS_HOME."
        ),
    )
    p.add_argument("--data", required=True, help="a sequence (at least two chunks long)")
    p.add_argument("--chunk-size", type=int, default=10)
    p.add_argument("--processes", type=int, default=2, help="pool processes per worker (default 2)")
    p.add_argument(
        "--kill-after",
        type=float,
        default=1.0,
        help="seconds after the first chunk is done (default 1; then as soon as one of its chunks is running)",
    )
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    p.set_defaults(handler=_bench_recovery)


class _LocalPools:
    """Local worker pools as ``posetrellis run`` starts them (:func:`services.cli.jobs.start_local_workers`)."""

    def start(self, settings: Any, processes: int) -> subprocess.Popen[bytes]:
        from services.cli.jobs import start_local_workers, wait_ready

        proc, log = start_local_workers(settings, processes)
        wait_ready(proc, log)
        return proc

    def kill(self, worker: subprocess.Popen[bytes]) -> None:
        os.killpg(worker.pid, signal.SIGKILL)
        worker.wait()

    def stop(self, worker: subprocess.Popen[bytes]) -> None:
        from services.cli.jobs import stop_local_workers

        stop_local_workers(worker)


def _bench_recovery(args: argparse.Namespace) -> int:
    from services.bench.recovery import JobFailed, bench_recovery

    if args.chunk_size < 1 or args.processes < 1 or args.kill_after < 0:
        raise CliError(
            f"--chunk-size and --processes must be at least 1 and --kill-after not negative, got {args.chunk_size}, "
            f"{args.processes} and {args.kill_after:g}"
        )
    seqs = sequence_paths(args.data)
    if len(seqs) != 1:
        raise CliError(f"--data {args.data}: holds {len(seqs)} sequences; name one")
    try:
        report = bench_recovery(
            seqs[0], _LocalPools(), chunk_size=args.chunk_size, processes=args.processes, kill_after=args.kill_after
        )
    except (JobFailed, ValueError) as exc:
        raise CliError(str(exc)) from None
    return emit(report, args.json)
