"""Throughput of the job pipeline with 1, 2, ... worker processes (``posetrellis bench scale``).

A benchmark submission of ``batch`` sequences (the ``single`` job on each; the sequences given, repeated
as needed) runs through the job pipeline once per number of local worker processes; one sequence also
runs directly (no queue), for the queue's overhead. The measured task times feed a model of many
workers (:mod:`services.jobs.simulate`): one job, and the submission with one trajectory worker and
with one trajectory queue consumer per sequence.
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

LIMIT_FACTOR = 1.1
"""The single trajectory worker is called the limit once the submission takes this much longer with it
than with one trajectory consumer per sequence."""


def bench_scale(
    sequences: Sequence[Path],
    workers: Sequence[int],
    simulate: Sequence[int],
    local_workers: LocalWorkers,
    *,
    chunk_size: int = 25,
    batch: int = 12,
) -> BenchReport:
    """Measure a benchmark submission's wall time with each number of worker processes, and model more.

    Parameters
    ----------
    sequences : sequence of Path
        The sequences (folders or archives) of the submission, repeated in turn up to ``batch`` jobs.
    workers : sequence of int
        Numbers of local worker processes to measure, each at least 1; the first is the baseline of
        the parallel efficiency.
    simulate : sequence of int
        Numbers of workers to model from the first measurement's task times.
    local_workers : callable
        Starts the worker processes (:data:`LocalWorkers`).
    chunk_size : int, frames
    batch : int
        Jobs in the submission, at least 1.

    Returns
    -------
    BenchReport
        ``document``: ``sequences``, ``batch``, ``frames``, ``direct_s``, ``measured``,
        ``overhead_ms_per_frame``, ``overhead_ms_per_task``, ``model``, ``batch_model``,
        ``trajectory_limit_workers``, ``timelines`` (per measurement: each task's process, start, end and CPU
        seconds from the enqueueing, and each process's busy and idle time, :mod:`services.jobs.timeline`).

    Notes
    -----
    Uses the configured broker and database (``POSETRELLIS_BROKER_URL`` / ``POSETRELLIS_DATABASE_URL``),
    or the embedded default in a temporary ``POSETRELLIS_HOME``.
    """
    if not sequences:
        raise ValueError("need at least one sequence")
    if not workers or min(workers) < 1 or not simulate or min(simulate) < 1:
        raise ValueError("workers and simulate must be non-empty lists of whole numbers of at least 1")
    if batch < 1 or chunk_size < 1:
        raise ValueError(f"batch and chunk_size must be at least 1, got {batch} and {chunk_size}")
    with contextlib.ExitStack() as stack:
        return _measure(bench_settings(stack), list(sequences), workers, simulate, local_workers, chunk_size, batch)


def bench_settings(stack: contextlib.ExitStack) -> Any:
    """The deployment a benchmark of the job pipeline runs on: the configured broker and database
    (``POSETRELLIS_BROKER_URL`` / ``POSETRELLIS_DATABASE_URL``), or, for the embedded default without a
    ``POSETRELLIS_HOME``, the embedded default in a temporary home that ``stack`` removes."""
    from services.settings import Settings

    env_settings = Settings()
    if env_settings.embedded_broker and not os.environ.get("POSETRELLIS_HOME"):
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="posetrellis-bench-"))
        return Settings(home=Path(tmp))
    return env_settings


def _measure(
    settings: Any,
    seq_paths: list[Path],
    workers: Sequence[int],
    simulate: Sequence[int],
    local_workers: LocalWorkers,
    chunk_size: int,
    batch_size: int,
) -> BenchReport:
    from services.io.sequence import open_sequence
    from services.jobs import submit
    from services.jobs.queue import client
    from services.jobs.status import wait_all
    from services.jobs.timeline import contention_line, process_use, spans, timeline_document, use_lines
    from services.persistence import repositories as repo
    from services.persistence.db import transaction
    from services.persistence.models import utcnow
    from services.persistence.schema import upgrade_database
    from services.persistence.storage import store_sequence
    from services.pipeline.config import job_config
    from services.pipeline.run import run_direct

    config = job_config("single", chunk_size=chunk_size)
    settings.ensure_home()
    upgrade_database(settings.database_url)
    app = client(settings)
    stored = [store_sequence(p, settings.sequences_dir) for p in seq_paths]
    plan = [stored[k % len(stored)] for k in range(batch_size)]
    frames = sum(s.frame_count for s in plan)

    with open_sequence(seq_paths[0]) as seq:
        start = time.perf_counter()
        run_direct(seq, config)
        direct_wall = time.perf_counter() - start
    direct_per_frame = direct_wall / max(stored[0].frame_count, 1)
    lines = [
        f"submission of {batch_size} jobs ({len(seq_paths)} sequence(s), {frames} triplets), broker "
        f"{settings.broker_url.split('://')[0]}, chunk size {chunk_size}, load average "
        + " ".join(f"{x:.1f}" for x in os.getloadavg())
    ]

    rows: list[dict[str, Any]] = []
    timelines: list[dict[str, Any]] = []
    use_text: list[str] = []
    jobs_times: list[tuple[list[float], float]] = []
    for n in workers:
        with transaction(settings.database_url) as s:
            sub = submit.create_submission(s, f"bench scale {n}", ["single"])
            job_ids = [
                submit.create_job(s, submit.record_sequence(s, st).id, config, submission_id=sub.id).id for st in plan
            ]
        # the workers start once the jobs exist: the pool warms up for them before it forks
        cpu_before = _children_cpu()
        with local_workers(settings, n):
            start = time.perf_counter()
            origin = utcnow()
            with transaction(settings.database_url) as s:
                for job_id in job_ids:
                    submit.enqueue(s, app, job_id)
            statuses = wait_all(settings, app, job_ids, poll=0.1)
            wall = time.perf_counter() - start
        # the pool has stopped and been waited for: its processes' CPU time (start-up included) is ours now
        cpu = _children_cpu() - cpu_before
        failed = [st for st in statuses if st["status"] != "done"]
        if failed:
            raise JobFailed(f"job {failed[0]['id']} failed: {failed[0]['error']}")
        times = []
        with transaction(settings.database_url) as s:
            for job_id, st in zip(job_ids, statuses, strict=True):
                chunks = [c.seconds or 0.0 for c in repo.chunks_of(s, job_id)]
                times.append((chunks, float((st["timings"] or {}).get("trajectory_seconds") or 0.0)))
            runs = spans(s, job_ids, origin)
        busy = sum(sum(c) + t for c, t in times)
        uses = process_use(runs, 0.0, wall, n)
        timelines.append(
            {"workers": n, "wall_s": wall, **timeline_document(runs, uses, {"enqueued": 0.0, "done": wall})}
        )
        use_text.append(f"  {n} process(es), seconds from the enqueueing of the submission:")
        use_text += ["  " + line for line in use_lines(uses, wall)]
        contended = contention_line(uses)
        if contended:
            use_text.append("  " + contended)
        if n == workers[0]:
            jobs_times = times
        rows.append(
            {
                "workers": n,
                "wall_s": wall,
                "triplets_per_s": frames / wall,
                "tasks": sum(len(c) + 1 for c, _ in times),
                "busy_s": busy,
                "occupancy": busy / (wall * n),
                "cpu_s": cpu,
                "cpu_percent": 100 * cpu / wall,
            }
        )
    base = rows[0]
    for r in rows:
        r["efficiency"] = (base["wall_s"] * base["workers"]) / (r["wall_s"] * r["workers"])
    overhead_task = max(0.0, (base["wall_s"] * base["workers"] - base["busy_s"]) / base["tasks"])
    overhead_frame = (base["wall_s"] * base["workers"]) / frames - direct_per_frame
    lines.append(f"direct (no queue, {seq_paths[0].name}): {1 / direct_per_frame:.2f} triplets/s")
    lines.append(
        "measured (efficiency against the first row; occupancy: task compute / (wall x processes); CPU: the "
        "pool's CPU time, start-up included):"
    )
    lines += throughput_lines(rows)
    lines += [f"  {r['workers']} process(es): {r['cpu_s']:.1f} CPU s, {r['cpu_percent']:.0f} % CPU" for r in rows]
    lines.append("where each process's time went (busy: running tasks; CPU: the share of that it got):")
    lines += use_text
    if overhead_frame < 0:
        lines.append("(the direct run was slower per triplet than the queued one: the machine's load changed)")
    lines.append(
        f"queue overhead: {overhead_frame * 1000:.0f} ms per triplet against the direct run, "
        f"{overhead_task * 1000:.0f} ms per task (queue round trip, loading and storing; measured with "
        f"{base['workers']} process(es))"
    )
    model, batch, limit = _models(jobs_times, overhead_task, simulate, frames, plan[0].frame_count)
    lines.append(f"model from the measured task times, one job of {plan[0].frame_count} frames:")
    lines += throughput_lines(model)
    lines.append("(one job is bounded by its longest chunk and its trajectory stage)")
    lines.append(f"model of the submission of {batch_size}: one trajectory worker, then one consumer per sequence:")
    lines += [
        f"{'workers':>7} {'wall s':>8} {'triplets/s':>11} {'efficiency':>10}   {'wall s':>8} {'triplets/s':>11}",
        *(
            f"{a['workers']:>7} {a['wall_s']:>8.2f} {a['triplets_per_s']:>11.2f} {a['efficiency']:>10.2f}   "
            f"{b['wall_s']:>8.2f} {b['triplets_per_s']:>11.2f}"
            for a, b in zip(batch["one"], batch["per_sequence"], strict=True)
        ),
    ]
    lines.append(
        "the single trajectory worker is the limit from "
        + (f"{limit} workers on" if limit is not None else f"none of these ({', '.join(map(str, simulate))})")
        + f"; one trajectory queue consumer per sequence (here {batch_size}) scales it"
    )
    document = {
        "sequences": [str(p) for p in seq_paths],
        "batch": batch_size,
        "frames": frames,
        "chunk_size": chunk_size,
        "broker": settings.broker_url.split("://")[0],
        "load_average": list(os.getloadavg()),
        "direct_s_per_frame": direct_per_frame,
        "measured": rows,
        "overhead_ms_per_frame": overhead_frame * 1000,
        "overhead_ms_per_task": overhead_task * 1000,
        "model": model,
        "batch_model": batch,
        "trajectory_limit_workers": limit,
        "timelines": timelines,
    }
    return BenchReport(tuple(lines), document)


def _models(
    jobs: Sequence[tuple[Sequence[float], float]],
    overhead: float,
    simulate: Sequence[int],
    frames: int,
    job_frames: int,
) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]], int | None]:
    """The one-job model, the submission's model with one and with per-sequence trajectory consumers,
    and the first simulated worker count at which the single trajectory worker is the limit."""
    from services.jobs.simulate import simulate_batch, simulate_makespan

    model = []
    for w in simulate:
        t = simulate_makespan(jobs[0][0], jobs[0][1], overhead, w)
        model.append({"workers": w, "wall_s": t, "triplets_per_s": job_frames / t})
    _efficiency(model)
    batch: dict[str, list[dict[str, Any]]] = {"one": [], "per_sequence": []}
    for w in simulate:
        for key, consumers in (("one", 1), ("per_sequence", len(jobs))):
            t = simulate_batch(jobs, overhead, w, trajectory_workers=consumers)
            batch[key].append({"workers": w, "wall_s": t, "triplets_per_s": frames / t})
    _efficiency(batch["one"])
    _efficiency(batch["per_sequence"])
    limit = next(
        (
            a["workers"]
            for a, b in zip(batch["one"], batch["per_sequence"], strict=True)
            if a["wall_s"] > LIMIT_FACTOR * b["wall_s"]
        ),
        None,
    )
    return model, batch, limit


def _children_cpu() -> float:
    """User and system CPU seconds of this process's waited-for children (and theirs)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _efficiency(rows: list[dict[str, Any]]) -> None:
    t1 = rows[0]["wall_s"] * rows[0]["workers"]
    for r in rows:
        r["efficiency"] = t1 / (r["wall_s"] * r["workers"])


def throughput_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """A table of workers, wall seconds, triplets per second and parallel efficiency (and occupancy, if there)."""
    occ = all("occupancy" in r for r in rows) and bool(rows)
    out = [
        f"{'workers':>7} {'wall s':>8} {'triplets/s':>11} {'efficiency':>10}" + (f" {'occupancy':>9}" if occ else "")
    ]
    out += [
        f"{r['workers']:>7} {r['wall_s']:>8.2f} {r['triplets_per_s']:>11.2f} {r['efficiency']:>10.2f}"
        + (f" {r['occupancy']:>9.2f}" if occ else "")
        for r in rows
    ]
    return out
