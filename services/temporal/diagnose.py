"""Search error or model error? The trellis's objective along chosen and near-truth trajectories.

When a temporal configuration's answers are worse than they could be (the verified hypotheses hold
poses much closer to the truth than the answers), either the search loses the trajectory that the
objective prefers (a search error: the List Viterbi, its window, or reading the answer back), or the
objective itself prefers a worse trajectory (a model error: the node log-likelihoods, Eq. 2, or the
transitions, Eq. 10 with the hypotheses' errors). :func:`best_path` is the exact best trajectory of
one track's trellis (plain Viterbi over the whole sequence, no window), optionally restricted to some
nodes per frame (for example those closest to the truth), and :func:`path_terms` splits a
trajectory's score into its node and transition sums, scored exactly as
:func:`services.temporal.trellis.extend` scores them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.temporal.config import TemporalConfig
from services.temporal.motion import MotionModel
from services.temporal.trellis import Nodes, transition_log_prob

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class PathScore:
    """A trajectory through one track's trellis and its score under the trellis's objective.

    Attributes
    ----------
    path : (T,) int array
        Node index per frame.
    node : (T,) float array
        Each frame's node log-likelihood along the path, nats.
    transition : (T,) float array
        Each frame's transition log-probability from the previous frame's node (0 for the first), nats.
    """

    path: IntArray
    node: FloatArray
    transition: FloatArray

    @property
    def score(self) -> float:
        return float(self.node.sum() + self.transition.sum())


def _check(frames: Sequence[int], nodes: Sequence[Nodes]) -> None:
    if len(frames) != len(nodes) or not len(nodes):
        raise ValueError(f"one Nodes per frame, at least one: got {len(frames)} frames and {len(nodes)} Nodes")
    if any(len(n) == 0 for n in nodes):
        raise ValueError("every frame needs at least one node (leave frames without the person out)")
    f = np.asarray(frames, dtype=np.int64)
    if np.any(np.diff(f) <= 0):
        raise ValueError("frame indices must increase")


def path_terms(
    frames: Sequence[int], nodes: Sequence[Nodes], path: Sequence[int], motion: MotionModel, config: TemporalConfig
) -> PathScore:
    """The node and transition terms of ``path`` (one node index per frame) under the trellis's objective.

    Parameters
    ----------
    frames : sequence of int
        Increasing frame indices (gaps are scored across, as the trellis does).
    nodes : sequence of Nodes
        Each frame's nodes (none empty).
    path : sequence of int
        A node index per frame.
    motion : MotionModel
        At the sequence's frame rate.
    config : TemporalConfig
    """
    _check(frames, nodes)
    p = np.asarray(path, dtype=np.int64)
    if p.shape != (len(nodes),) or np.any(p < 0) or any(int(p[k]) >= len(n) for k, n in enumerate(nodes)):
        raise ValueError("path must hold one valid node index per frame")
    node = np.array([nodes[k].log_likelihood[p[k]] for k in range(len(nodes))], dtype=np.float64)
    trans = np.zeros(len(nodes))
    for k in range(1, len(nodes)):
        a, b = nodes[k - 1], nodes[k]
        one_a = Nodes(
            a.poses[p[k - 1], None],
            a.roots[p[k - 1], None],
            a.log_likelihood[p[k - 1], None],
            a.predicted[p[k - 1], None],
        )
        one_b = Nodes(b.poses[p[k], None], b.roots[p[k], None], b.log_likelihood[p[k], None], b.predicted[p[k], None])
        trans[k] = float(transition_log_prob(one_a, one_b, int(frames[k]) - int(frames[k - 1]), motion, config)[0, 0])
    return PathScore(p, node, trans)


def best_path(
    frames: Sequence[int],
    nodes: Sequence[Nodes],
    motion: MotionModel,
    config: TemporalConfig,
    allowed: Sequence[BoolArray | None] | None = None,
) -> PathScore:
    """The exact best trajectory (plain Viterbi over all frames) under the trellis's objective.

    Parameters
    ----------
    frames, nodes, motion, config
        As for :func:`path_terms`.
    allowed : sequence of (M_t,) bool arrays or None, optional
        Per frame, the nodes the trajectory may use (None, or no node allowed: every node).

    Returns
    -------
    PathScore
        Ties go to the lowest node index.
    """
    _check(frames, nodes)
    if allowed is not None and len(allowed) != len(nodes):
        raise ValueError(f"allowed needs one entry per frame, got {len(allowed)} for {len(nodes)} frames")
    back: list[IntArray] = []
    score = np.zeros(0)
    for k, n in enumerate(nodes):
        ll = np.asarray(n.log_likelihood, dtype=np.float64).copy()
        if allowed is not None and allowed[k] is not None:
            mask = np.asarray(allowed[k], dtype=bool)
            if mask.shape != ll.shape:
                raise ValueError(f"frame {frames[k]}: allowed has shape {mask.shape}, the frame {ll.shape} nodes")
            if mask.any():
                ll = np.where(mask, ll, -np.inf)
        if k == 0:
            score = ll
            continue
        t = transition_log_prob(nodes[k - 1], n, int(frames[k]) - int(frames[k - 1]), motion, config)
        c = score[:, None] + t
        bp = np.argmax(c, axis=0)
        score = c[bp, np.arange(len(ll))] + ll
        back.append(bp.astype(np.int64))
    path = [int(np.argmax(score))]
    for bp in reversed(back):
        path.append(int(bp[path[-1]]))
    return path_terms(frames, nodes, path[::-1], motion, config)


@dataclass(frozen=True)
class HypothesisErrors:
    """The error of the verified hypothesis closest to the truth, over person-frames.

    Attributes
    ----------
    angle_rms_deg : (13,) float array
        Root-mean-square error per pose component (the torso heading wrapped), degrees.
    root_rms_m : float
        Root-mean-square error of the root per axis (pooled over x, y, z), metres.
    joint_cm : float
        Mean Eq. 8 error of the closest hypothesis (the oracle), cm.
    n : int
        Person-frames.
    """

    angle_rms_deg: FloatArray
    root_rms_m: float
    joint_cm: float
    n: int


def closest_errors(
    poses: FloatArray, roots: FloatArray, true_pose: FloatArray, true_root: FloatArray, true_joints: FloatArray
) -> tuple[int, FloatArray, FloatArray, float]:
    """The hypothesis closest to the truth by Eq. 8 and its errors.

    Parameters
    ----------
    poses : (M, 13) float array, radians
    roots : (M, 3) float array, metres
    true_pose : (13,) float array, radians
    true_root : (3,) float array, metres
    true_joints : (8, 3) float array, metres
        The truth that Eq. 8 measures against (the ground truth's joints).

    Returns
    -------
    index : int
    angle_error : (13,) float array, radians (heading wrapped to ``(-pi, pi]``)
    root_error : (3,) float array, metres
    joint_error : float, metres
    """
    from services.body.model import forward_kinematics, joint_distance
    from services.temporal.motion import wrap_delta

    P = np.asarray(poses, dtype=np.float64)
    X = np.asarray(roots, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 13 or X.shape != (P.shape[0], 3) or P.shape[0] == 0:
        raise ValueError(f"need at least one hypothesis, poses (M, 13) and roots (M, 3); got {P.shape} and {X.shape}")
    joints = np.stack([forward_kinematics(P[i], X[i])[0] for i in range(P.shape[0])])
    d = joint_distance(joints, np.asarray(true_joints, dtype=np.float64)[None])
    k = int(np.argmin(d))
    e = P[k] - np.asarray(true_pose, dtype=np.float64)
    e[0] = wrap_delta(e[0])
    return k, e, X[k] - np.asarray(true_root, dtype=np.float64), float(d[k])


def hypothesis_errors(
    angle_errors: Sequence[FloatArray], root_errors: Sequence[FloatArray], joint_errors: Sequence[float]
) -> HypothesisErrors:
    """Pool :func:`closest_errors` over person-frames (radians and metres in, degrees and metres out)."""
    if not len(angle_errors) or len(angle_errors) != len(root_errors) or len(angle_errors) != len(joint_errors):
        raise ValueError("need the same, non-zero number of angle, root and joint errors")
    A = np.asarray(angle_errors, dtype=np.float64)
    R = np.asarray(root_errors, dtype=np.float64)
    return HypothesisErrors(
        angle_rms_deg=np.degrees(np.sqrt((A**2).mean(axis=0))),
        root_rms_m=float(np.sqrt((R**2).mean())),
        joint_cm=100.0 * float(np.mean(joint_errors)),
        n=len(A),
    )
