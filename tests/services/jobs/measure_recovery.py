"""Measure a job whose worker is SIGKILLed whole against the undisturbed job (the figure of benchmarks.md).

``python -m tests.services.jobs.measure_recovery SEQUENCE [CHUNK] [PROCESSES] [REDIS_DB]`` on the machine's
Redis and PostgreSQL (as the integration tests find them), with the default liveness settings, no beat and
nobody reconciling but the workers: the ``single`` job once undisturbed, once with its worker (main process
and pool) killed 5 s after its first chunk finished and a new worker started at once, and once undisturbed
again; prints the three wall times and whether the results are identical. Not a test: it prints figures.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from services.pipeline.config import job_config
from tests.services.jobs.conftest import comparable, redis_pg_deployment


def main(argv: list[str]) -> None:
    seq = Path(argv[0])
    chunk = int(argv[1]) if len(argv) > 1 else 10
    processes = int(argv[2]) if len(argv) > 2 else 2
    redis_db = int(argv[3]) if len(argv) > 3 else 13
    config = job_config("single", chunk_size=chunk)
    with tempfile.TemporaryDirectory() as tmp, redis_pg_deployment(Path(tmp), redis_db, stall_seconds=120.0) as dep:
        s = dep.settings
        print(f"heartbeat {s.heartbeat_seconds} s, dead after {s.worker_dead_seconds} s, stall {s.stall_seconds} s")

        def undisturbed() -> tuple[int, float]:
            worker = dep.start_worker(concurrency=processes)
            start = time.monotonic()
            job = dep.submit(seq, config)
            assert dep.poll(job, timeout=1800)["status"] == "done"
            wall = time.monotonic() - start
            os.killpg(worker.pid, signal.SIGTERM)
            worker.wait()
            return job, wall

        j0, t0 = undisturbed()
        print(f"undisturbed: {t0:.1f} s (load {os.getloadavg()[0]:.1f})", flush=True)
        victim = dep.start_worker(concurrency=processes)
        start = time.monotonic()
        j1 = dep.submit(seq, config)
        while not any(c.status == "done" for c in dep.chunks(j1)):
            time.sleep(0.05)
        time.sleep(5.0)
        held = [c.chunk for c in dep.chunks(j1) if c.status == "running"]
        os.killpg(victim.pid, signal.SIGKILL)
        victim.wait()
        killed = time.monotonic() - start
        replacement = dep.start_worker(concurrency=processes)
        assert dep.poll(j1, timeout=1800)["status"] == "done"
        t1 = time.monotonic() - start
        os.killpg(replacement.pid, signal.SIGTERM)
        replacement.wait()
        same = comparable(dep.result(j0)) == comparable(dep.result(j1))
        _, t2 = undisturbed()
        print(
            f"killed whole at {killed:.1f} s holding chunks {held}, done at {t1:.1f} s; undisturbed again "
            f"{t2:.1f} s; {t1 - max(t0, t2):+.1f} to {t1 - min(t0, t2):+.1f} s against undisturbed; identical "
            f"results: {same} (load {os.getloadavg()[0]:.1f})"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
