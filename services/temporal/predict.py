"""Pose predictions of paper Eq. 11: ``pi_t+1 = pi_t + delta``, delta drawn from the motion model.

A predicted pose must be one the body can take. Each prediction is checked against
:mod:`services.body.model`: an angle outside its joint limit is clipped to the limit (or the
prediction dropped, with ``outside="drop"``); a prediction that breaks the anatomical rules
(:func:`~services.body.model.anatomically_plausible`) or whose parts interpenetrate
(:func:`~services.body.model.self_collisions`) is dropped. The counts are returned with the kept
predictions, so a caller can report them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.model import DEFAULT_BODY, BodyModel, anatomically_plausible, as_poses, self_collisions, wrap_angle
from services.temporal.motion import MotionModel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

OUTSIDE_POLICIES = ("clip", "drop")


@dataclass(frozen=True, eq=False)
class PosePredictions:
    """Kept pose predictions and what happened to the others.

    Attributes
    ----------
    poses : (M, 13) float array, radians
        The kept predictions (torso_phi wrapped to [-pi, pi)).
    source : (M,) int array
        Index of the input pose each was predicted from.
    n_in : int
        Predictions made.
    n_clipped : int
        Kept predictions with at least one angle clipped into its joint limits.
    n_outside : int
        Dropped for an angle outside its limits (``outside="drop"`` only).
    n_implausible : int
        Dropped by the anatomical rules.
    n_colliding : int
        Dropped for self-collision.
    """

    poses: FloatArray
    source: IntArray
    n_in: int
    n_clipped: int
    n_outside: int
    n_implausible: int
    n_colliding: int

    @property
    def n_dropped(self) -> int:
        return self.n_outside + self.n_implausible + self.n_colliding

    def counts(self) -> dict[str, int]:
        """The counts by name, for a report."""
        return {
            "predicted": self.n_in,
            "kept": int(self.poses.shape[0]),
            "clipped": self.n_clipped,
            "dropped_outside_limits": self.n_outside,
            "dropped_implausible": self.n_implausible,
            "dropped_colliding": self.n_colliding,
        }


def predict_poses(
    poses: ArrayLike,
    deltas: ArrayLike,
    body: BodyModel = DEFAULT_BODY,
    outside: str = "clip",
    check_collisions: bool = True,
) -> PosePredictions:
    """``poses + deltas`` (Eq. 11) checked against the body's limits, anatomy and self-collision.

    Parameters
    ----------
    poses : (K, 13) float array, radians
        The last pose of each sampled trajectory.
    deltas : (K, 13) float array, radians
        Changes drawn from the motion model (:meth:`MotionModel.sample_deltas`).
    body : BodyModel
        Whose limits and parts the predictions are checked against.
    outside : {"clip", "drop"}
        What to do with an angle outside its joint limit (the torso turn wraps and never is).
    check_collisions : bool
        Drop self-colliding predictions (the most expensive check).
    """
    if outside not in OUTSIDE_POLICIES:
        raise ValueError(f"outside must be one of {', '.join(OUTSIDE_POLICIES)}, got {outside!r}")
    P, _ = as_poses(poses)
    D, _ = as_poses(deltas)
    if D.shape != P.shape:
        raise ValueError(f"deltas must have the shape of poses {P.shape}, got {D.shape}")
    Q = P + D
    Q[:, 0] = wrap_angle(Q[:, 0])
    source = np.arange(Q.shape[0], dtype=np.int64)
    lim = body.limits
    lo, hi = lim[1:, 0], lim[1:, 1]
    out_of = np.any((Q[:, 1:] < lo) | (Q[:, 1:] > hi), axis=1)
    n_clipped = n_outside = 0
    if outside == "clip":
        n_clipped = int(out_of.sum())
        Q[:, 1:] = np.clip(Q[:, 1:], lo, hi)
    else:
        n_outside = int(out_of.sum())
        Q, source = Q[~out_of], source[~out_of]
    ok = anatomically_plausible(Q, body) if Q.shape[0] else np.zeros(0, dtype=bool)
    n_implausible = int((~ok).sum())
    if outside == "clip":
        n_clipped -= int(out_of[source[~ok]].sum())
    Q, source = Q[ok], source[ok]
    n_colliding = 0
    if check_collisions and Q.shape[0]:
        hit = self_collisions(Q, body)
        n_colliding = int(hit.sum())
        if outside == "clip":
            n_clipped -= int(out_of[source[hit]].sum())
        Q, source = Q[~hit], source[~hit]
    return PosePredictions(Q, source, int(P.shape[0]), n_clipped, n_outside, n_implausible, n_colliding)


def sample_pose_predictions(
    rng: np.random.Generator,
    model: MotionModel,
    poses: ArrayLike,
    fps: float | None = None,
    frames_apart: int = 1,
    body: BodyModel = DEFAULT_BODY,
    outside: str = "clip",
    check_collisions: bool = True,
) -> PosePredictions:
    """One prediction per pose ``(K, 13)``: a change drawn from ``model`` at ``fps``, then :func:`predict_poses`."""
    P, _ = as_poses(poses)
    deltas = model.sample_deltas(rng, P.shape[0], fps=fps, frames_apart=frames_apart)
    return predict_poses(P, deltas, body, outside, check_collisions)
