"""A job whose worker is killed whole, against the undisturbed job (``posetrellis bench recovery``).

The ``single`` job on one sequence runs three times through the job pipeline, each time on a freshly
started local worker: undisturbed; with its worker (main process and pool) SIGKILLed ``kill_after`` seconds
after the job's first chunk is done (then as soon as it holds a chunk, unless stage 1 is over) and a new
worker started at once; and undisturbed again. Nobody
reconciles but the workers themselves (their heartbeats, :mod:`services.jobs.recovery`): no beat, and the
benchmark only reads the job's status. Reports the three wall times (the killed run's includes the new
worker's start-up) and whether the results are identical.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Any, Protocol

from services.bench.report import BenchReport


class JobFailed(RuntimeError):
    """A benchmark job ended in failure or did not finish (the message says which and why)."""


class Pools(Protocol):
    """Starts, kills and stops local workers (the CLI's, :mod:`services.cli.bench_recovery`)."""

    def start(self, settings: Any, processes: int) -> Any:
        """A worker of ``processes`` pool processes serving ``settings``' broker, ready; returns its handle."""

    def kill(self, worker: Any) -> None:
        """SIGKILL the worker whole (main process and pool) and wait for it."""

    def stop(self, worker: Any) -> None:
        """Stop the worker cleanly and wait for it."""


def bench_recovery(
    sequence: Path,
    pools: Pools,
    *,
    chunk_size: int = 10,
    processes: int = 2,
    kill_after: float = 1.0,
    timeout: float = 1800.0,
) -> BenchReport:
    """Measure the undisturbed job, the job whose worker is killed whole, and the undisturbed job again.

    Parameters
    ----------
    sequence : Path
        A sequence folder or archive.
    pools : Pools
        Starts, kills and stops the local workers.
    chunk_size : int, frames
        At least 1; the job needs two chunks or more for a chunk to be held when the worker is killed.
    processes : int
        Pool processes per worker, at least 1.
    kill_after : float, seconds
        The worker is killed this long after the job's first chunk is done (or as soon after as one of
        the job's chunks is running, unless stage 1 is over by then).
    timeout : float, seconds
        Each run gives up (``JobFailed``) after this long.

    Returns
    -------
    BenchReport
        ``document``: ``sequence``, ``chunk_size``, ``processes``, ``kill_after_s``, the liveness settings
        (``heartbeat_s``, ``worker_dead_s``, ``stall_s``), ``undisturbed_s`` (both runs), ``killed_at_s``,
        ``held_chunks``, ``killed_done_s``, ``extra_s`` (against the slower and the faster undisturbed
        run), ``identical``, ``broker``, ``load_average``.

    Raises
    ------
    ValueError
        On a bad argument.
    JobFailed
        If a job fails or does not finish within ``timeout``.

    Notes
    -----
    Uses the configured broker and database (``POSETRELLIS_BROKER_URL`` / ``POSETRELLIS_DATABASE_URL``),
    or the embedded default in a temporary ``POSETRELLIS_HOME``.
    """
    if chunk_size < 1 or processes < 1 or kill_after < 0 or timeout <= 0:
        raise ValueError(
            f"need chunk_size >= 1, processes >= 1, kill_after >= 0 and timeout > 0, got {chunk_size}, "
            f"{processes}, {kill_after} and {timeout}"
        )
    from services.bench.scale import bench_settings

    with contextlib.ExitStack() as stack:
        return _measure(bench_settings(stack), Path(sequence), pools, chunk_size, processes, kill_after, timeout)


def _measure(
    settings: Any, sequence: Path, pools: Pools, chunk_size: int, processes: int, kill_after: float, timeout: float
) -> BenchReport:
    from services.jobs import status as job_status
    from services.jobs import submit
    from services.jobs.queue import client
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.persistence.schema import upgrade_database
    from services.persistence.storage import store_sequence
    from services.pipeline.config import job_chunks, job_config
    from services.pipeline.result import result_content

    config = job_config("single", chunk_size=chunk_size)
    settings.ensure_home()
    upgrade_database(settings.database_url)
    app = client(settings)
    stored = store_sequence(sequence, settings.sequences_dir)
    if len(job_chunks(list(stored.frame_indices), config)) < 2:
        raise ValueError(
            f"{sequence.name} has {stored.frame_count} frames: one chunk of {chunk_size}; need two or more"
        )

    def submit_job() -> int:
        with transaction(settings.database_url) as s:
            job_id = int(submit.create_job(s, submit.record_sequence(s, stored).id, config).id)
            submit.enqueue(s, app, job_id)
        return job_id

    def poll(job_id: int, until: Any = None) -> dict[str, Any]:
        # reads only: the workers are the ones that must find and send again what the killed one held
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with transaction(settings.database_url) as s:
                st = job_status.job_status(s, job_id)
                chunks = repo.chunks_of(s, job_id)
            if st["status"] in ("done", "failed") or (until is not None and until(chunks)):
                if st["status"] == "failed":
                    raise JobFailed(f"job {job_id} failed: {st['error']}")
                return st
            time.sleep(0.05)
        raise JobFailed(f"job {job_id} did not finish within {timeout:g} s")

    def undisturbed() -> tuple[int, float]:
        worker = pools.start(settings, processes)
        try:
            start = time.monotonic()
            job_id = submit_job()
            poll(job_id)
            return job_id, time.monotonic() - start
        finally:
            pools.stop(worker)

    def result(job_id: int) -> dict[str, Any]:
        with transaction(settings.database_url) as s:
            return result_content(job_status.job_result(s, job_id))

    j0, t0 = undisturbed()
    victim = pools.start(settings, processes)
    start = time.monotonic()
    j1 = submit_job()
    poll(j1, lambda chunks: any(c.status == "done" for c in chunks))
    time.sleep(kill_after)
    # the point is a worker killed while it holds a chunk: wait for one to be running unless stage 1 is over
    poll(j1, lambda chunks: any(c.status == "running" for c in chunks) or all(c.status == "done" for c in chunks))
    with transaction(settings.database_url) as s:
        held = [int(c.chunk) for c in repo.chunks_of(s, j1) if c.status == "running"]
    pools.kill(victim)
    killed = time.monotonic() - start
    replacement = pools.start(settings, processes)
    try:
        poll(j1)
        t1 = time.monotonic() - start
    finally:
        pools.stop(replacement)
    same = result(j0) == result(j1)
    j2, t2 = undisturbed()
    same = same and result(j2) == result(j0)
    load = list(os.getloadavg())
    broker = settings.broker_url.split("://")[0]
    lines = [
        f"the single job on {sequence.name} ({stored.frame_count} frames, chunks of {chunk_size}), {processes} pool "
        f"process(es) per worker, broker {broker}; heartbeat {settings.heartbeat_seconds:g} s, dead after "
        f"{settings.worker_dead_seconds:g} s, stall {settings.stall_seconds:g} s",
        f"undisturbed: {t0:.1f} s",
        f"worker killed whole at {killed:.1f} s holding chunk(s) {held or 'none'}, a new worker started at once: "
        f"done at {t1:.1f} s",
        f"undisturbed again: {t2:.1f} s",
        f"killed against undisturbed: {t1 - max(t0, t2):+.1f} to {t1 - min(t0, t2):+.1f} s; identical results: "
        f"{'yes' if same else 'NO'}; load average " + " ".join(f"{x:.1f}" for x in load),
    ]
    document = {
        "sequence": str(sequence),
        "chunk_size": chunk_size,
        "processes": processes,
        "kill_after_s": kill_after,
        "heartbeat_s": settings.heartbeat_seconds,
        "worker_dead_s": settings.worker_dead_seconds,
        "stall_s": settings.stall_seconds,
        "broker": broker,
        "undisturbed_s": [t0, t2],
        "killed_at_s": killed,
        "held_chunks": held,
        "killed_done_s": t1,
        "extra_s": [t1 - max(t0, t2), t1 - min(t0, t2)],
        "identical": same,
        "load_average": load,
    }
    return BenchReport(tuple(lines), document)
