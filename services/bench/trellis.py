"""List Viterbi speed (``posetrellis bench trellis``): milliseconds per frame of the N-best recursion.

Each frame has ``detections + predictions`` nodes (the paper: 300 + 200) with random node
log-likelihoods and transitions (normal, scale 1 and 3; fixed seed); the random numbers are drawn
before the clock starts. Per ``n_best``, the figures are the mean CPU time (``process_time``, the
process's one computing thread) and wall time of :func:`~services.temporal.list_viterbi.list_viterbi_step`
per frame, and of :func:`~services.temporal.list_viterbi.best_paths` (all ``N`` trajectories over the
window) per frame, after a warm-up that compiles the kernels.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.bench.report import BenchReport
from services.temporal.list_viterbi import best_paths, list_viterbi_step


def bench_trellis(
    n_best: Sequence[int] = (500, 50),
    detections: int = 300,
    predictions: int = 200,
    frames: int = 100,
    window: int = 50,
    seed: int = 0,
) -> BenchReport:
    """Run the List Viterbi recursion over random trellises and time it per frame.

    Parameters
    ----------
    n_best : sequence of int
        The ``N`` values measured, each on the same trellis.
    detections, predictions : int
        Nodes per frame are their sum.
    frames : int
        Frames pushed per ``N`` (the first, without transitions, is not timed).
    window : int
        Frames of back pointers kept.
    seed : int

    Returns
    -------
    BenchReport
        ``document``: ``rows`` (``n_best``, ``nodes``, ``frames``, ``step_cpu_ms``, ``step_wall_ms``,
        ``best_cpu_ms``, ``best_wall_ms``: means per frame), and the settings.
    """
    m = detections + predictions
    if detections < 0 or predictions < 0 or m < 1:
        raise ValueError(
            f"detections and predictions must be non-negative with a positive sum, got {detections}, {predictions}"
        )
    if frames < 2:
        raise ValueError(f"frames must be at least 2, got {frames}")
    if not n_best or min(n_best) < 1:
        raise ValueError(f"n_best values must be positive, got {list(n_best)}")
    rng = np.random.default_rng(seed)
    node_ll = rng.normal(size=(frames, m))
    trans = [rng.normal(scale=1.0 + 2.0 * (t % 2), size=(m, m)) for t in range(frames - 1)]
    warm = list_viterbi_step(None, np.zeros(3), None, 0, 2, 2)
    best_paths(list_viterbi_step(warm, np.zeros(2), np.zeros((3, 2)), 1, 2, 2))
    rows: list[dict[str, Any]] = []
    for n in n_best:
        state = list_viterbi_step(None, node_ll[0], None, 0, n, window)
        step_cpu = step_wall = best_cpu = best_wall = 0.0
        for t in range(1, frames):
            c0, w0 = time.process_time(), time.perf_counter()
            state = list_viterbi_step(state, node_ll[t], trans[t - 1], t, n, window)
            c1, w1 = time.process_time(), time.perf_counter()
            best_paths(state)
            c2, w2 = time.process_time(), time.perf_counter()
            step_cpu += c1 - c0
            step_wall += w1 - w0
            best_cpu += c2 - c1
            best_wall += w2 - w1
        timed = frames - 1
        rows.append(
            {
                "n_best": int(n),
                "nodes": m,
                "frames": timed,
                "step_cpu_ms": round(1e3 * step_cpu / timed, 3),
                "step_wall_ms": round(1e3 * step_wall / timed, 3),
                "best_cpu_ms": round(1e3 * best_cpu / timed, 3),
                "best_wall_ms": round(1e3 * best_wall / timed, 3),
            }
        )
    lines = [
        f"List Viterbi: {m} nodes per frame ({detections} detections + {predictions} predictions), "
        f"window {window}, {frames - 1} timed frames",
        f"{'N':>6} {'step cpu ms':>12} {'step wall ms':>13} {'best cpu ms':>12} {'best wall ms':>13}",
        *(
            f"{r['n_best']:>6} {r['step_cpu_ms']:>12.2f} {r['step_wall_ms']:>13.2f} "
            f"{r['best_cpu_ms']:>12.2f} {r['best_wall_ms']:>13.2f}"
            for r in rows
        ),
        "ms per frame; step = list_viterbi_step, best = best_paths of all N over the window",
    ]
    document = {
        "rows": rows,
        "detections": detections,
        "predictions": predictions,
        "window": window,
        "seed": seed,
    }
    return BenchReport(lines=tuple(lines), document=document)
