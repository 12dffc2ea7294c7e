"""A model of a job on many workers, from measured task times (for ``posetrellis bench scale``)."""

from __future__ import annotations

import heapq
from collections.abc import Sequence


def simulate_makespan(
    chunk_seconds: Sequence[float], trajectory_seconds: float, overhead_seconds: float, workers: int
) -> float:
    """Wall time of one job when its chunk tasks are taken first-come first-served by ``workers`` processes.

    Each task costs its measured compute time plus ``overhead_seconds`` (queue round trip, loading,
    storing); the trajectory stage starts when the last chunk ends and runs on one process.

    Parameters
    ----------
    chunk_seconds : sequence of float
        Compute time of each stage-1 task, in queue order.
    trajectory_seconds : float
        Compute time of stage 2.
    overhead_seconds : float
        Per-task overhead.
    workers : int
        Number of worker processes, at least 1.
    """
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if overhead_seconds < 0 or trajectory_seconds < 0 or any(c < 0 for c in chunk_seconds):
        raise ValueError("times must not be negative")
    free = [0.0] * workers
    heapq.heapify(free)
    end = 0.0
    for c in chunk_seconds:
        start = heapq.heappop(free)
        finish = start + c + overhead_seconds
        end = max(end, finish)
        heapq.heappush(free, finish)
    return end + trajectory_seconds + overhead_seconds


def simulate_batch(
    jobs: Sequence[tuple[Sequence[float], float]],
    overhead_seconds: float,
    workers: int,
    trajectory_workers: int = 1,
) -> float:
    """Wall time of a batch of jobs submitted together (a benchmark submission).

    All chunk tasks go first-come first-served, job after job, to ``workers`` frame processes;
    each job's trajectory stage starts on one of ``trajectory_workers`` processes (the
    deployment's trajectory worker) once its last chunk is done.

    Parameters
    ----------
    jobs : sequence of (chunk seconds, trajectory seconds)
    """
    if workers < 1 or trajectory_workers < 1:
        raise ValueError(f"workers and trajectory_workers must be at least 1, got {workers} and {trajectory_workers}")
    free = [0.0] * workers
    heapq.heapify(free)
    ready = []
    for chunks, traj in jobs:
        if traj < 0 or any(c < 0 for c in chunks):
            raise ValueError("times must not be negative")
        end = 0.0
        for c in chunks:
            start = heapq.heappop(free)
            finish = start + c + overhead_seconds
            end = max(end, finish)
            heapq.heappush(free, finish)
        ready.append((end, traj))
    tfree = [0.0] * trajectory_workers
    heapq.heapify(tfree)
    makespan = 0.0
    for end, traj in sorted(ready):
        start = max(end, heapq.heappop(tfree))
        finish = start + traj + overhead_seconds
        makespan = max(makespan, finish)
        heapq.heappush(tfree, finish)
    return makespan
