"""Throughput of the job pipeline with 1, 2, ... worker processes (``posetrellis bench scale``).

The ``single`` job on one sequence runs directly (no queue), then through the job pipeline once per
number of local worker processes; the measured task times feed a model of many workers
(:mod:`services.jobs.simulate`: first-come first-served chunks, then the serial trajectory stage).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from services.bench.report import BenchReport


class JobFailed(RuntimeError):
    """A benchmark job ended in failure (the message says which and why)."""


LocalWorkers = Callable[[Any, int], AbstractContextManager[object]]
"""``(settings, n)`` -> a context in which ``n`` local worker processes serve ``settings``' broker, ready."""


def bench_scale(
    sequence: Path,
    workers: Sequence[int],
    simulate: Sequence[int],
    local_workers: LocalWorkers,
    *,
    chunk_size: int = 25,
    batch: int = 12,
) -> BenchReport:
    """Measure the ``single`` job's wall time directly and with each number of worker processes, and model more.

    Parameters
    ----------
    sequence : Path
        The sequence (folder or archive).
    workers : sequence of int
        Numbers of local worker processes to measure, each at least 1.
    simulate : sequence of int
        Numbers of workers to model from the first measurement's task times.
    local_workers : callable
        Starts the worker processes (:data:`LocalWorkers`).
    chunk_size : int, frames
    batch : int
        Jobs in the modelled benchmark submission.

    Returns
    -------
    BenchReport
        ``document``: ``sequence``, ``frames``, ``direct_s``, ``measured``, ``overhead_ms_per_frame``,
        ``overhead_ms_per_task``, ``model``, ``batch_model``.

    Notes
    -----
    Uses the configured broker and database (``POSETRELLIS_BROKER_URL`` / ``POSETRELLIS_DATABASE_URL``),
    or the embedded default in a temporary ``POSETRELLIS_HOME``.
    """
    from services.settings import Settings

    if not workers or min(workers) < 1 or not simulate or min(simulate) < 1:
        raise ValueError("workers and simulate must be non-empty lists of whole numbers of at least 1")
    env_settings = Settings()
    with contextlib.ExitStack() as stack:
        if env_settings.embedded_broker and not os.environ.get("POSETRELLIS_HOME"):
            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="posetrellis-bench-"))
            settings = Settings(home=Path(tmp))
        else:
            settings = env_settings
        return _measure(settings, sequence, workers, simulate, local_workers, chunk_size, batch)


def _measure(
    settings: Any,
    seq_path: Path,
    workers: Sequence[int],
    simulate: Sequence[int],
    local_workers: LocalWorkers,
    chunk_size: int,
    batch_size: int,
) -> BenchReport:
    from services.io.sequence import open_sequence
    from services.jobs import submit
    from services.jobs.queue import client
    from services.jobs.simulate import simulate_batch, simulate_makespan
    from services.jobs.status import wait
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.persistence.schema import upgrade_database
    from services.persistence.storage import store_sequence
    from services.pipeline.config import job_config
    from services.pipeline.run import run_direct

    config = job_config("single", chunk_size=chunk_size)
    settings.ensure_home()
    upgrade_database(settings.database_url)
    app = client(settings)

    with open_sequence(seq_path) as seq:
        frames = seq.n_frames
        start = time.perf_counter()
        run_direct(seq, config)
        direct_wall = time.perf_counter() - start
    lines = [
        f"sequence {seq_path} ({frames} frames), broker {settings.broker_url.split('://')[0]}, chunk size {chunk_size}"
    ]

    rows: list[dict[str, Any]] = []
    chunk_seconds: list[float] = []
    traj_seconds = 0.0
    for n in workers:
        stored = store_sequence(seq_path, settings.sequences_dir)
        with transaction(settings.database_url) as s:
            job_id = submit.create_job(s, submit.record_sequence(s, stored).id, config).id
        with local_workers(settings, n):
            start = time.perf_counter()
            with transaction(settings.database_url) as s:
                submit.enqueue(s, app, job_id)
            status = wait(settings, app, job_id, poll=0.05)
            wall = time.perf_counter() - start
        if status["status"] != "done":
            raise JobFailed(f"job {job_id} failed: {status['error']}")
        with transaction(settings.database_url) as s:
            chunks = [c.seconds or 0.0 for c in repo.chunks_of(s, job_id)]
        if n == workers[0]:
            chunk_seconds = chunks
            traj_seconds = float((status["timings"] or {}).get("trajectory_seconds") or 0.0)
        rows.append({"workers": n, "wall_s": wall, "triplets_per_s": frames / wall, "chunks": len(chunks)})
    base = rows[0]
    for r in rows:
        r["efficiency"] = (base["wall_s"] * base["workers"]) / (r["wall_s"] * r["workers"])
    tasks = len(chunk_seconds) + 1
    overhead_task = max(0.0, (base["wall_s"] * base["workers"] - sum(chunk_seconds) - traj_seconds) / tasks)
    overhead_frame = (base["wall_s"] * base["workers"] - direct_wall) / frames
    lines.append(f"direct (no queue): {direct_wall:.2f} s, {frames / direct_wall:.2f} triplets/s")
    lines += throughput_lines(rows)
    lines.append(
        f"queue overhead: {overhead_frame * 1000:.0f} ms per frame, {overhead_task * 1000:.0f} ms per task "
        f"(measured with {base['workers']} worker(s))"
    )
    model = []
    for w in simulate:
        t = simulate_makespan(chunk_seconds, traj_seconds, overhead_task, w)
        model.append({"workers": w, "wall_s": t, "triplets_per_s": frames / t})
    t1 = model[0]["wall_s"] * model[0]["workers"]
    for m in model:
        m["efficiency"] = t1 / (m["wall_s"] * m["workers"])
    lines.append("model from the measured task times (per job of this sequence):")
    lines += throughput_lines(model)
    lines.append("(one job is bounded by its longest chunk and its serial trajectory stage)")
    batch = []
    jobs = [(chunk_seconds, traj_seconds)] * batch_size
    for w in simulate:
        t = simulate_batch(jobs, overhead_task, w)
        batch.append({"workers": w, "wall_s": t, "triplets_per_s": frames * batch_size / t})
    tb = batch[0]["wall_s"] * batch[0]["workers"]
    for m in batch:
        m["efficiency"] = tb / (m["wall_s"] * m["workers"])
    lines.append(f"model of a benchmark submission of {batch_size} such sequences (one trajectory worker):")
    lines += throughput_lines(batch)
    document = {
        "sequence": str(seq_path),
        "frames": frames,
        "direct_s": direct_wall,
        "measured": rows,
        "overhead_ms_per_frame": overhead_frame * 1000,
        "overhead_ms_per_task": overhead_task * 1000,
        "model": model,
        "batch_model": batch,
    }
    return BenchReport(tuple(lines), document)


def throughput_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """A table of workers, wall seconds, triplets per second and parallel efficiency."""
    out = [f"{'workers':>7} {'wall s':>8} {'triplets/s':>11} {'efficiency':>10}"]
    out += [
        f"{r['workers']:>7} {r['wall_s']:>8.2f} {r['triplets_per_s']:>11.2f} {r['efficiency']:>10.2f}" for r in rows
    ]
    return out
