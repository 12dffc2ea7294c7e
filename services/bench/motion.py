"""Speed of the motion model's pieces (``posetrellis bench motion``): transition densities, pose
predictions and the root filter, on one core with the packaged model."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from services.bench.render import rate
from services.bench.report import BenchReport


def bench_motion(seconds: float = 1.0, seed: int = 0, sizes: Sequence[int] = (100, 500, 1000)) -> BenchReport:
    """Milliseconds per call of the temporal stage's motion pieces.

    * ``transition_log_prob`` between ``A = B = size`` poses (the trellis' pairwise term);
    * ``sample_pose_predictions`` of K = 200 poses (with the anatomy and self-collision checks);
    * ``predictive_position`` of a 50-frame trajectory (filter and one prediction).

    Returns
    -------
    BenchReport
        ``document``: ``rows`` (``what``, ``size``, ``ms``), ``seed``, ``seconds``.
    """
    from services.body.model import DEFAULT_LIMITS, anatomically_plausible
    from services.io.motion_model import load_motion_model
    from services.temporal.kalman import predictive_position
    from services.temporal.predict import sample_pose_predictions

    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    if not sizes or min(sizes) < 1:
        raise ValueError(f"sizes must be positive, got {list(sizes)}")
    model = load_motion_model()
    rng = np.random.default_rng(seed)
    cand = rng.uniform(DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1], size=(20000, 13))
    poses = cand[anatomically_plausible(cand)]
    n = max(max(sizes), 200)
    poses = poses[np.arange(2 * n) % len(poses)]
    roots = rng.normal(scale=0.5, size=(2 * n, 3)) + np.array([0.0, 0.0, 1.2])
    rows: list[dict[str, Any]] = []

    def add(what: str, size: str, per_second: float) -> None:
        rows.append({"what": what, "size": size, "ms": round(1000.0 / per_second, 3)})

    for s in sizes:
        a, b = slice(0, s), slice(n, n + s)
        add(
            "transition_log_prob",
            f"{s}x{s}",
            rate(lambda i, a=a, b=b: model.transition_log_prob(poses[a], roots[a], poses[b], roots[b]), seconds),
        )
    pick = poses[:200]
    add(
        "sample_pose_predictions",
        "200",
        rate(lambda i: sample_pose_predictions(np.random.default_rng(i), model, pick), seconds),
    )
    track = np.cumsum(rng.normal(scale=0.03, size=(50, 3)), axis=0)
    add(
        "predictive_position",
        "50 frames",
        rate(lambda i: predictive_position(track, 1.0 / model.fps, model.root_process_std), seconds),
    )
    lines = [f"{'measurement':<26} {'size':>10} {'ms':>9}"]
    lines += [f"{r['what']:<26} {r['size']:>10} {r['ms']:>9.3f}" for r in rows]
    lines.append(f"(one core, the packaged motion model at {model.fps:g} fps, {seconds:g} s each, seed {seed})")
    return BenchReport(tuple(lines), {"rows": rows, "seed": seed, "seconds": seconds})
