"""The pool's timeline: which process ran which task when, and where the processes were idle.

Every delivery that does work records a :class:`~services.persistence.models.TaskRun` (start, end, CPU
seconds, frames; :mod:`services.jobs.runners`). :func:`spans` reads a set of jobs' runs as seconds from an
origin (the moment the work was enqueued); :func:`process_use` sums them per process over a window: busy
and idle seconds, the idle gaps, and the CPU the process got while busy. ``posetrellis bench scale
--timeline`` and ``posetrellis run --timeline`` write and print them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy.orm import Session

from services.persistence import repositories as repo

GAP_SECONDS = 0.05
"""Idle stretches of a process shorter than this are not listed (they are still counted as idle)."""


@dataclass(frozen=True)
class Span:
    """One task run: ``start`` and ``end`` in seconds from the timeline's origin."""

    worker: str
    kind: str
    job_id: int
    chunk: int | None
    start: float
    end: float
    cpu_seconds: float
    frames: int


@dataclass(frozen=True)
class ProcessUse:
    """How one process spent a window: busy (running tasks) and idle seconds, and its idle gaps.

    ``cpu_s`` is the CPU the process got while busy; ``cpu_s / busy_s`` below 1 means its tasks waited (for
    the database, or for a core that other work held)."""

    worker: str
    tasks: int
    busy_s: float
    cpu_s: float
    idle_s: float
    gaps: tuple[tuple[float, float], ...]


def _aware(t: datetime) -> datetime:
    # SQLite returns naive datetimes (stored as UTC)
    return t if t.tzinfo else t.replace(tzinfo=UTC)


def spans(session: Session, job_ids: Iterable[int], origin: datetime) -> list[Span]:
    """The jobs' task runs as :class:`Span` s, seconds from ``origin`` (an aware datetime), by start."""
    o = _aware(origin)
    return [
        Span(
            worker=r.worker,
            kind=r.kind,
            job_id=int(r.job_id),
            chunk=None if r.chunk is None else int(r.chunk),
            start=(_aware(r.started_at) - o).total_seconds(),
            end=(_aware(r.finished_at) - o).total_seconds(),
            cpu_seconds=float(r.cpu_seconds),
            frames=int(r.frames),
        )
        for r in repo.task_runs(session, job_ids)
    ]


def process_use(runs: Sequence[Span], start: float, end: float, processes: int | None = None) -> list[ProcessUse]:
    """Per process (by ``worker``), how the window ``[start, end]`` seconds was spent.

    Parameters
    ----------
    runs : sequence of Span
        The task runs; each process runs one task at a time (spans of one worker do not overlap).
    start, end : float
        The window, seconds from the spans' origin (the part of each span outside it is left out).
    processes : int, optional
        The pool's size: processes that ran no task in the window are listed as wholly idle
        (``idle-1``, ...), so that a pool that left a process unused shows it.

    Returns
    -------
    list of ProcessUse
        By worker name, then the unused processes.

    Raises
    ------
    ValueError
        If ``end`` is before ``start``, or one worker's spans overlap.
    """
    if end < start:
        raise ValueError(f"the window ends ({end:g} s) before it starts ({start:g} s)")
    by: dict[str, list[Span]] = {}
    for r in sorted(runs, key=lambda r: (r.worker, r.start)):
        by.setdefault(r.worker, []).append(r)
    out = []
    for worker, mine in sorted(by.items()):
        busy = cpu = 0.0
        gaps = []
        t = start
        for r in mine:
            a, b = max(r.start, start), min(r.end, end)
            if a < t - 1e-6 and b > t:
                raise ValueError(f"{worker} ran two tasks at once at {a:.3f} s")
            if b <= a:
                continue
            if a - t >= GAP_SECONDS:
                gaps.append((t, a))
            busy += b - a
            cpu += r.cpu_seconds * (b - a) / max(r.end - r.start, 1e-9)
            t = max(t, b)
        if end - t >= GAP_SECONDS:
            gaps.append((t, end))
        out.append(ProcessUse(worker, len(mine), busy, cpu, (end - start) - busy, tuple(gaps)))
    for k in range(max(0, (processes or 0) - len(out))):
        out.append(ProcessUse(f"idle-{k + 1}", 0, 0.0, 0.0, end - start, ((start, end),) if end > start else ()))
    return out


def use_lines(uses: Sequence[ProcessUse], wall: float, largest_gaps: int = 3) -> list[str]:
    """A line per process: tasks, busy share of ``wall``, CPU while busy, idle seconds and the longest gaps."""
    lines = []
    for u in uses:
        top = sorted(u.gaps, key=lambda g: g[0] - g[1])[:largest_gaps]
        gaps = ", ".join(f"{b - a:.2f} s at {a:.1f}" for a, b in sorted(top))
        cpu = f"{100 * u.cpu_s / u.busy_s:.0f} %" if u.busy_s > 0 else "-"
        lines.append(
            f"  {u.worker}: {u.tasks} task(s), busy {100 * u.busy_s / wall if wall > 0 else 0:.0f} % of "
            f"{wall:.1f} s (CPU {cpu} of that), idle {u.idle_s:.2f} s in {len(u.gaps)} gap(s)"
            + (f", longest {gaps}" if gaps else "")
        )
    return lines


CONTENDED_CPU_SHARE = 0.8
"""Below this CPU share while busy, a measurement says that other work on the machine held the cores."""


def contention_line(uses: Sequence[ProcessUse]) -> str | None:
    """A line saying that the processes got less than :data:`CONTENDED_CPU_SHARE` of a core while busy (other
    work held the cores, so wall times and efficiencies say little about the pool), or None."""
    busy = sum(u.busy_s for u in uses)
    share = sum(u.cpu_s for u in uses) / busy if busy > 0 else 1.0
    if share >= CONTENDED_CPU_SHARE:
        return None
    return (
        f"  (while busy the processes got {100 * share:.0f} % of a core each: other work held the cores, so this "
        "measurement's wall time says little about the pool)"
    )


def timeline_document(runs: Sequence[Span], uses: Sequence[ProcessUse], marks: Mapping[str, float]) -> dict[str, Any]:
    """JSON-ready: ``marks`` (named moments, seconds from the origin), ``spans`` and per-process ``use``."""
    return {
        "marks": dict(marks),
        "spans": [asdict(r) for r in runs],
        "use": [{**asdict(u), "gaps": [list(g) for g in u.gaps]} for u in uses],
    }
