"""Predictions from a track's N best trajectories (paper Eq. 11), to be verified in the next frame.

K trajectories are drawn from the N best, with replacement and in proportion to their probability
(``exp`` of their log-probabilities, normalised over the N). For each, the pose at its last node
plus a change drawn from the motion model (:func:`services.temporal.predict.sample_pose_predictions`:
clipped into the joint limits, implausible and self-colliding poses dropped), and a root drawn from the
predictive distribution of a constant-velocity Kalman filter over the trajectory's roots in the window
(:mod:`services.temporal.kalman`; :func:`kalman_predict_batch` runs it over all K at once).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.temporal.config import TemporalConfig
from services.temporal.kalman import DEFAULT_INITIAL_VELOCITY_STD
from services.temporal.list_viterbi import best_paths
from services.temporal.motion import MotionModel
from services.temporal.predict import sample_pose_predictions
from services.temporal.trellis import Nodes, TrackWindow

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class PredictionCounts:
    """What became of the predictions made: drawn, kept, clipped into limits, dropped (by reason)."""

    predicted: int = 0
    kept: int = 0
    clipped: int = 0
    dropped_implausible: int = 0
    dropped_colliding: int = 0

    def __add__(self, other: PredictionCounts) -> PredictionCounts:
        return PredictionCounts(
            self.predicted + other.predicted,
            self.kept + other.kept,
            self.clipped + other.clipped,
            self.dropped_implausible + other.dropped_implausible,
            self.dropped_colliding + other.dropped_colliding,
        )


def _per_axis(v: FloatArray) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape == (1,):
        return np.repeat(a, 3)
    if a.shape == (2,):
        return np.array([a[0], a[0], a[1]])
    return a


def kalman_predict_batch(
    positions: FloatArray,
    dt: float,
    process_std: FloatArray,
    measurement_std: float,
    steps: int = 1,
    initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
) -> tuple[FloatArray, FloatArray]:
    """The predicted root ``steps`` frames after each trajectory's last frame, for K trajectories at once.

    The same filter as :func:`services.temporal.kalman.predictive_position` (whose axes are
    independent), run as ``3 K`` two-state filters in parallel.

    Parameters
    ----------
    positions : (K, T, 3) float array, metres
        Each trajectory's roots, one per frame ``dt`` seconds apart; NaN rows are frames without one
        (each trajectory's first row must be a measurement).
    dt : float, seconds
    process_std : float or (2,) or (3,) float array, m s^-1.5
    measurement_std : float, metres
    steps : int

    Returns
    -------
    mean : (K, 3) float array, metres
    var : (K, 3) float array, m^2
        Per-axis variance of the predicted position (the axes are independent).
    """
    Z = np.asarray(positions, dtype=np.float64)
    if Z.ndim != 3 or Z.shape[2] != 3 or Z.shape[1] == 0:
        raise ValueError(f"positions must have shape (K, T, 3), got {Z.shape}")
    if Z.shape[0] and np.isnan(Z[:, 0, 0]).any():
        raise ValueError("each trajectory's first position must be measured")
    q = _per_axis(process_std) ** 2
    r = float(measurement_std) ** 2
    # per (trajectory, axis): mean (p, v), covariance [[a, b], [b, c]]
    p = Z[:, 0, :].copy()
    v = np.zeros_like(p)
    a = np.full_like(p, r)
    b = np.zeros_like(p)
    c = np.full_like(p, initial_velocity_std**2)
    q11, q12, q22 = q * dt**3 / 3, q * dt**2 / 2, q * dt

    def predict_step() -> None:
        nonlocal p, a, b, c
        p = p + dt * v
        a, b, c = a + 2 * dt * b + dt * dt * c + q11, b + dt * c + q12, c + q22

    for t in range(1, Z.shape[1]):
        predict_step()
        z = Z[:, t, :]
        seen = ~np.isnan(z)
        s = a + r
        k1, k2 = a / s, b / s
        innov = np.where(seen, z - p, 0.0)
        k1, k2 = np.where(seen, k1, 0.0), np.where(seen, k2, 0.0)
        p, v = p + k1 * innov, v + k2 * innov
        # Joseph form for the 2x2 case with H = [1, 0]
        a_new = (1 - k1) ** 2 * a + k1 * k1 * r
        b_new = (1 - k1) * (b - k2 * a) + k1 * k2 * r
        c_new = c - 2 * k2 * b + k2 * k2 * a + k2 * k2 * r
        a, b, c = a_new, b_new, c_new
    for _ in range(int(steps)):
        predict_step()
    return p, a


def predict(
    window: TrackWindow,
    frame: int,
    motion: MotionModel,
    config: TemporalConfig,
    rng: np.random.Generator,
    fps: float,
    observed_root: FloatArray | None = None,
) -> tuple[Nodes, PredictionCounts]:
    """``config.predictions`` predicted poses for ``frame`` from a track's N best trajectories.

    With ``observed_root`` (the pre-processing's root of the person in ``frame``, metres), each
    trajectory's predicted root is updated with it as one more Kalman measurement (per axis, noise
    ``config.detection_root_std_m``) before it is drawn: the frame's own detection is the best
    evidence of where the person is, and without it the predicted roots drift away from the person
    over a window.

    Returns
    -------
    nodes : Nodes
        The kept predictions (``predicted`` True; log-likelihood 0 until verified).
    counts : PredictionCounts
    """
    k = int(config.predictions)
    if k == 0:
        return Nodes.empty(), PredictionCounts()
    paths, scores, frames = best_paths(window.viterbi)
    if paths.shape[0] == 0:
        return Nodes.empty(), PredictionCounts()
    w = np.exp(scores - scores.max())
    w = np.where(np.isfinite(w), w, 0.0)
    chosen = rng.choice(paths.shape[0], size=k, p=w / w.sum())
    last = int(np.flatnonzero(frames == window.last_found)[-1])
    ahead = int(frame - window.last_found)
    last_nodes = window.nodes[last]
    node = paths[chosen, last]
    poses = last_nodes.poses[node]
    # each chosen trajectory's roots, one row per frame from its first node on (NaN: no node there);
    # every trajectory passes the same empty frames, so they share one frame axis
    present = [j for j in range(frames.shape[0]) if len(window.nodes[j])]
    f0 = int(frames[present[0]])
    roots = np.full((k, int(frames[-1]) - f0 + 1, 3), np.nan)
    for j in present:
        roots[:, int(frames[j]) - f0] = window.nodes[j].roots[paths[chosen, j]]
    mean, var = kalman_predict_batch(
        roots,
        1.0 / fps,
        motion.root_process_std,
        config.root_measurement_std,
        steps=int(frame - frames[-1]),
    )
    if observed_root is not None:
        z = np.asarray(observed_root, dtype=np.float64).reshape(1, 3)
        r = config.detection_root_std_m**2
        gain = var / (var + r)
        mean = mean + gain * (z - mean)
        var = var * (1.0 - gain)
    new_roots = mean + rng.standard_normal((k, 3)) * np.sqrt(var)
    pp = sample_pose_predictions(rng, motion, poses, frames_apart=ahead, check_collisions=config.check_collisions)
    counts = PredictionCounts(
        predicted=pp.n_in,
        kept=int(pp.poses.shape[0]),
        clipped=pp.n_clipped,
        dropped_implausible=pp.n_implausible + pp.n_outside,
        dropped_colliding=pp.n_colliding,
    )
    kept_roots = new_roots[pp.source]
    nodes = Nodes(pp.poses, kept_roots, np.zeros(len(pp.source)), np.ones(len(pp.source), dtype=bool))
    return nodes, counts
