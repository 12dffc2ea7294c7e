"""Pruning the pose grid beyond the body model's rules: anatomical rules per arm and a plausibility
model learned from the training motion clips (issue 17).

The body model's own rules (:func:`services.body.model.anatomically_plausible`) and the collision
test (:func:`services.body.model.self_collisions`) keep 56 % of the paper's grid, 76 times the 15
million poses per elevation set the paper kept with the same discretisation. This module adds, each
opt-in per library (:attr:`services.hypotheses.library.LibraryParams.pruning`):

Rules (:data:`ARM_RULES`, applied to each arm alike; the angles mirror between the arms)
    ``straight_elbow_twist``
        With the elbow straight (flexion below 10 degrees) the shoulder twist moves no joint: it
        only rolls the hand about the forearm, which a real forearm does by itself (pronation, which
        the model lacks). Keep only the twist state nearest 0.
    ``forward_gimbal``
        With the upper arm straight forward (shoulder theta at 90 degrees) the Euler angles lock:
        ``Rx(phi) Ry(-90) Rz(psi) = Ry(-90) Rz(psi - phi)``, so every abduction state is the same
        arm with another twist (beyond the twist limits for most). Keep only the abduction state
        nearest 0; its twist states span the twist range.
    ``wrist_across_back``
        The wrist may not cross the body's midline behind the torso's coronal plane: reaching across
        the back needs shoulder extension, adduction and internal rotation together, which brings
        the hand at most to the small of the back near the spine.

Learned model (:class:`Occupancy`, :func:`fit_occupancy`)
    The states real people take: each training frame's angles are mapped to their nearest states
    (per angle), made canonical by the rules above (a frame with a straight elbow counts for the
    twist state the rule keeps), and counted per factor: one occupancy for both arms (the left
    arm's and the mirrored right arm's frames pooled, so that the library stays symmetric), one
    for the torso tilt (bend, lean) and one for the head (turn, nod). A state is kept when at least
    ``min_frames`` frames take it, and then also its neighbours within ``margin`` states along each
    angle (a margin of 1 over all four arm angles keeps 3^4 neighbours of each occupied state).

Coverage (:func:`coverage`)
    The Eq. 8 distance from each frame of a clip to its nearest library pose, exact: with the roots
    aligned (the torso centres coincide) the mean over the 8 joints is, for a fixed torso state, a
    sum of a head term, a left-arm term and a right-arm term, so the nearest pose is found factor by
    factor with the pairwise collisions between factors respected (a compiled search; the plain
    reference over every pose is :func:`coverage_reference`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from services.body.model import DEFAULT_BODY, N_DOF, BodyModel, forward_kinematics, wrap_angle
from services.hypotheses.grid import (
    ARM_LEFT,
    ARM_RIGHT,
    HEAD,
    TORSO_TILT,
    ConfigurationFactors,
    FactorMasks,
    PoseGrid,
    factor_states,
    rest_pose,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

STRAIGHT_ELBOW_DEG = 10.0
"""Elbow flexion below which the arm counts as straight (``straight_elbow_twist``)."""
GIMBAL_DEG = 89.9
"""Shoulder theta from which the upper arm counts as straight forward (``forward_gimbal``)."""


def _state_nearest_zero(values: FloatArray) -> int:
    return int(np.argmin(np.abs(values) + 1e-9 * np.arange(len(values))))


def _straight_elbow_twist(arm: FloatArray, arm_states: Sequence[FloatArray], body: BodyModel) -> BoolArray:
    keep_psi = arm_states[2][_state_nearest_zero(arm_states[2])]
    straight = arm[:, 3] < np.deg2rad(STRAIGHT_ELBOW_DEG)
    out: BoolArray = straight & ~np.isclose(arm[:, 2], keep_psi)
    return out


def _forward_gimbal(arm: FloatArray, arm_states: Sequence[FloatArray], body: BodyModel) -> BoolArray:
    keep_phi = arm_states[0][_state_nearest_zero(arm_states[0])]
    forward = np.abs(arm[:, 1]) >= np.deg2rad(GIMBAL_DEG)
    out: BoolArray = forward & ~np.isclose(arm[:, 0], keep_phi)
    return out


def left_arm_joints(arm: FloatArray, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """Shoulder, elbow and wrist ``(N, 3, 3)`` in the torso frame of a left arm with angles ``(N, 4)``."""
    P = np.repeat(rest_pose(body)[None], len(arm), axis=0)
    P[:, 0:3] = 0.0
    P[:, list(ARM_LEFT)] = arm
    out: FloatArray = forward_kinematics(P, None, body)[:, 2:5]
    return out


def _wrist_across_back(arm: FloatArray, arm_states: Sequence[FloatArray], body: BodyModel) -> BoolArray:
    w = left_arm_joints(arm, body)[:, 2]
    out: BoolArray = (w[:, 1] < 0.0) & (w[:, 0] < 0.0)
    return out


@dataclass(frozen=True)
class Rule:
    """One anatomical rule on an arm: ``removes(arm (N, 4) radians, the arm's 4 state arrays, body) -> (N,) bool``."""

    name: str
    reason: str
    removes: Callable[[FloatArray, Sequence[FloatArray], BodyModel], BoolArray]


ARM_RULES: dict[str, Rule] = {
    r.name: r
    for r in (
        Rule(
            "straight_elbow_twist",
            "straight elbow (< 10 deg): the twist moves no joint, only rolls the hand (forearm pronation, which "
            "the model lacks); keep the twist state nearest 0",
            _straight_elbow_twist,
        ),
        Rule(
            "forward_gimbal",
            "upper arm straight forward (theta 90 deg): Rx(phi) Ry(-90) Rz(psi) = Ry(-90) Rz(psi - phi), every "
            "abduction state is the same arm twisted; keep the abduction state nearest 0",
            _forward_gimbal,
        ),
        Rule(
            "wrist_across_back",
            "the wrist may not cross the midline behind the torso's coronal plane (reaching across the back "
            "needs extension, adduction and internal rotation together)",
            _wrist_across_back,
        ),
    )
}
"""The anatomical rules, in the order they are applied and counted."""

LEARNED = "learned"
"""The name of the learned plausibility model in :attr:`LibraryParams.pruning`."""


def _check_rules(names: Sequence[str]) -> None:
    unknown = [n for n in names if n not in ARM_RULES and n != LEARNED]
    if unknown:
        raise ValueError(f"unknown pruning step(s) {unknown}; choose from {[*ARM_RULES, LEARNED]}")


def arm_rule_removes(
    name: str, arm: FloatArray, arm_states: Sequence[FloatArray], body: BodyModel = DEFAULT_BODY
) -> BoolArray:
    """``(N,)`` bool: the arm states ``(N, 4)`` (radians; left-arm convention) that rule ``name`` removes."""
    _check_rules([name])
    if name == LEARNED:
        raise ValueError("the learned model is not a rule: use Occupancy")
    A = np.asarray(arm, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 4:
        raise ValueError(f"arm angles must have shape (N, 4) (shoulder phi, theta, psi, elbow), got {A.shape}")
    return ARM_RULES[name].removes(A, arm_states, body)


# -- the learned model ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Occupancy:
    """The states real people take, per factor, on one discretisation.

    Attributes
    ----------
    arm : (n_arm,) bool array
        Kept arm states over the arm's product (shoulder phi, theta, psi, elbow; lexicographic,
        :func:`services.hypotheses.grid.factor_states`), for both arms alike.
    tilt : (n_tilt,) bool array
        Kept (torso_theta, torso_psi) states.
    head : (n_head,) bool array
        Kept (head_phi, head_psi) states.
    arm_frames, tilt_frames, head_frames : int arrays
        Frames per state (the arm's counts both arms' frames).
    margin, min_frames : int
        As in :func:`fit_occupancy`.
    """

    arm: BoolArray
    tilt: BoolArray
    head: BoolArray
    arm_frames: IntArray
    tilt_frames: IntArray
    head_frames: IntArray
    margin: int
    min_frames: int

    def masks(self) -> FactorMasks:
        """The masks for :func:`services.hypotheses.grid.body_configurations`."""
        return FactorMasks(tilt=self.tilt, head=self.head, left=self.arm, right=self.arm)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (what :attr:`LibraryParams.occupancy` holds): the sizes of each factor's product and
        the kept states as indices into it."""
        return {
            "margin": self.margin,
            "min_frames": self.min_frames,
            "sizes": {"arm": int(self.arm.size), "tilt": int(self.tilt.size), "head": int(self.head.size)},
            "arm": np.flatnonzero(self.arm).tolist(),
            "tilt": np.flatnonzero(self.tilt).tolist(),
            "head": np.flatnonzero(self.head).tolist(),
        }


def occupancy_from_dict(d: Any, states: Sequence[FloatArray]) -> Occupancy:
    """Rebuild an :class:`Occupancy` from :meth:`Occupancy.to_dict` for the library's ``states`` (frame counts zero).

    Raises
    ------
    ValueError
        When the document is malformed or was fitted on other states.
    """
    sizes = {
        "arm": int(np.prod([len(states[c]) for c in ARM_LEFT])),
        "tilt": int(np.prod([len(states[c]) for c in TORSO_TILT])),
        "head": int(np.prod([len(states[c]) for c in HEAD])),
    }
    if not isinstance(d, dict) or not all(isinstance(d.get(k), list) for k in sizes):
        raise ValueError("an occupancy must be an object with 'arm', 'tilt' and 'head' lists of state indices")
    if d.get("sizes") != sizes:
        raise ValueError(f"the occupancy was fitted on states with products {d.get('sizes')}, these have {sizes}")
    masks = {}
    for k, n in sizes.items():
        idx = d[k]
        if not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n for i in idx):
            raise ValueError(f"occupancy '{k}' must hold state indices in [0, {n})")
        m = np.zeros(n, dtype=bool)
        m[np.asarray(idx, dtype=np.int64)] = True
        masks[k] = m
    return Occupancy(
        arm=masks["arm"],
        tilt=masks["tilt"],
        head=masks["head"],
        arm_frames=np.zeros(sizes["arm"], dtype=np.int64),
        tilt_frames=np.zeros(sizes["tilt"], dtype=np.int64),
        head_frames=np.zeros(sizes["head"], dtype=np.int64),
        margin=int(d.get("margin", 0)),
        min_frames=int(d.get("min_frames", 1)),
    )


def nearest_states(values: FloatArray, states: FloatArray) -> IntArray:
    """Index of the nearest state of each value (``(N,)`` radians in, ``(N,)`` int out; ties to the lower)."""
    out: IntArray = np.abs(np.asarray(values, dtype=np.float64)[:, None] - states[None]).argmin(axis=1)
    return out


def _flat(idx: IntArray, sizes: tuple[int, ...]) -> IntArray:
    out: IntArray = np.ravel_multi_index(tuple(idx.T), sizes)
    return out


def _dilate(mask: BoolArray, sizes: tuple[int, ...], margin: int) -> BoolArray:
    grid = mask.reshape(sizes)
    out = grid.copy()
    if margin > 0:
        occupied = np.argwhere(grid)
        for off in itertools.product(range(-margin, margin + 1), repeat=len(sizes)):
            q = np.clip(occupied + np.array(off), 0, np.array(sizes) - 1)
            out[tuple(q.T)] = True
    flat: BoolArray = out.reshape(-1)
    return flat


def canonical_arm_states(
    idx: IntArray, arm_states: Sequence[FloatArray], rules: Sequence[str], body: BodyModel = DEFAULT_BODY
) -> IntArray:
    """Arm state indices ``(N, 4)`` moved to the state the redundancy rules keep for the same joints.

    ``straight_elbow_twist`` moves the twist of a straight arm to the state nearest 0,
    ``forward_gimbal`` the abduction of an arm straight forward to the state nearest 0 (its twist
    then is not the same rotation, only the nearest kept one: the rule's point is that one abduction
    state represents the others).
    """
    out = np.array(idx, dtype=np.int64, copy=True)
    if "straight_elbow_twist" in rules:
        straight = arm_states[3][out[:, 3]] < np.deg2rad(STRAIGHT_ELBOW_DEG)
        out[straight, 2] = _state_nearest_zero(arm_states[2])
    if "forward_gimbal" in rules:
        forward = np.abs(arm_states[1][out[:, 1]]) >= np.deg2rad(GIMBAL_DEG)
        out[forward, 0] = _state_nearest_zero(arm_states[0])
    return out


def fit_occupancy(
    clips: Sequence[FloatArray],
    states: Sequence[FloatArray],
    rules: Sequence[str] = (),
    margin: int = 0,
    min_frames: int = 1,
) -> Occupancy:
    """The plausibility model of the given clips' frames (only those: pass the training clips).

    Parameters
    ----------
    clips : sequence of (F, 13) float arrays, radians
        The frames' angles (:class:`services.motion.track.BodyMotion` ``angles``).
    states : 13 float arrays, radians
        The library's angle states.
    rules : names of :data:`ARM_RULES`
        Frames are made canonical by these (:func:`canonical_arm_states`) before counting.
    margin : int
        Neighbours (in states, along each angle) of every kept state that are kept too.
    min_frames : int
        A state is kept when at least this many frames take it.
    """
    if not clips:
        raise ValueError("fit_occupancy needs at least one clip")
    if margin < 0 or min_frames < 1:
        raise ValueError(f"need margin >= 0 and min_frames >= 1, got {margin} and {min_frames}")
    _check_rules(rules)
    A = np.concatenate([np.asarray(c, dtype=np.float64).reshape(-1, N_DOF) for c in clips])
    if not np.all(np.isfinite(A)):
        raise ValueError("clip angles must be finite")

    def cells(cols: tuple[int, ...]) -> IntArray:
        return np.stack([nearest_states(A[:, c], states[c]) for c in cols], axis=1)

    arm_states = [states[c] for c in ARM_LEFT]
    arm_sizes = tuple(len(s) for s in arm_states)
    arm_idx = np.concatenate([cells(ARM_LEFT), cells(ARM_RIGHT)])
    arm_idx = canonical_arm_states(arm_idx, arm_states, rules)
    tilt_sizes = tuple(len(states[c]) for c in TORSO_TILT)
    head_sizes = tuple(len(states[c]) for c in HEAD)
    counts = {
        "arm": np.bincount(_flat(arm_idx, arm_sizes), minlength=int(np.prod(arm_sizes))),
        "tilt": np.bincount(_flat(cells(TORSO_TILT), tilt_sizes), minlength=int(np.prod(tilt_sizes))),
        "head": np.bincount(_flat(cells(HEAD), head_sizes), minlength=int(np.prod(head_sizes))),
    }
    sizes = {"arm": arm_sizes, "tilt": tilt_sizes, "head": head_sizes}
    kept = {k: _dilate(counts[k] >= min_frames, sizes[k], margin) for k in counts}
    return Occupancy(
        arm=kept["arm"],
        tilt=kept["tilt"],
        head=kept["head"],
        arm_frames=counts["arm"].astype(np.int64),
        tilt_frames=counts["tilt"].astype(np.int64),
        head_frames=counts["head"].astype(np.int64),
        margin=margin,
        min_frames=min_frames,
    )


def pruning_masks(
    states: Sequence[FloatArray],
    rules: Sequence[str],
    occupancy: Occupancy | None = None,
    body: BodyModel = DEFAULT_BODY,
) -> FactorMasks:
    """The factor masks of the rules ``rules`` (and the learned model, when given)."""
    _check_rules(rules)
    st = list(states)
    arm_states = [st[c] for c in ARM_LEFT]
    _, arm = factor_states(st, ARM_LEFT)
    keep = np.ones(len(arm), dtype=bool)
    for name in rules:
        if name != LEARNED:
            keep &= ~ARM_RULES[name].removes(arm, arm_states, body)
    tilt = np.ones(int(np.prod([len(st[c]) for c in TORSO_TILT])), dtype=bool)
    head = np.ones(int(np.prod([len(st[c]) for c in HEAD])), dtype=bool)
    if LEARNED in rules:
        if occupancy is None:
            raise ValueError("the 'learned' pruning step needs an Occupancy")
        if (
            occupancy.arm.shape != keep.shape
            or occupancy.tilt.shape != tilt.shape
            or occupancy.head.shape != head.shape
        ):
            raise ValueError("the occupancy was fitted on other states than these")
        keep &= occupancy.arm
        tilt &= occupancy.tilt
        head &= occupancy.head
    return FactorMasks(tilt=tilt, head=head, left=keep, right=keep.copy())


# -- coverage ---------------------------------------------------------------------------------------------------
def _torso_rotations(states: Sequence[FloatArray], tilt_idx: IntArray) -> FloatArray:
    """``(n_phi * n_tilt, 3, 3)`` torso rotations, heading-major."""
    from services.body.model import rot_x, rot_y, rot_z

    phi = states[0]
    th = states[TORSO_TILT[0]][tilt_idx[:, 0]]
    ps = states[TORSO_TILT[1]][tilt_idx[:, 1]]
    Rt = rot_y(th) @ rot_x(ps)
    out: FloatArray = np.einsum("kab,tbc->ktac", rot_z(phi), Rt).reshape(-1, 3, 3)
    return out


@numba.njit(cache=True)
def _nearest_kernel(
    Y: FloatArray,
    Rs: FloatArray,
    shoulders: FloatArray,
    head_pts: FloatArray,
    left_pts: FloatArray,
    right_pts: FloatArray,
    lh: NDArray[np.bool_],
    rh: NDArray[np.bool_],
    lr: NDArray[np.bool_],
) -> FloatArray:  # pragma: no cover - compiled; checked against coverage_reference
    n_f, n_t = Y.shape[0], Rs.shape[0]
    n_h, n_l, n_r = head_pts.shape[0], left_pts.shape[0], right_pts.shape[0]
    out = np.full(n_f, np.inf)
    y = np.zeros((8, 3))
    cH = np.zeros(n_h)
    cL = np.zeros(n_l)
    cR = np.zeros(n_r)
    for f in range(n_f):
        best = np.inf
        for t in range(n_t):
            R = Rs[t]
            # the truth in this torso state's frame (rotation keeps distances)
            for j in range(8):
                for a in range(3):
                    y[j, a] = R[0, a] * Y[f, j, 0] + R[1, a] * Y[f, j, 1] + R[2, a] * Y[f, j, 2]
            base = np.sqrt(np.sum(y[0] ** 2))
            for k in range(2):
                base += np.sqrt(np.sum((shoulders[k] - y[2 + 3 * k]) ** 2))
            mh = np.inf
            for h in range(n_h):
                cH[h] = np.sqrt(np.sum((head_pts[h] - y[1]) ** 2))
                mh = min(mh, cH[h])
            ml = np.inf
            for i in range(n_l):
                cL[i] = np.sqrt(np.sum((left_pts[i, 0] - y[3]) ** 2)) + np.sqrt(np.sum((left_pts[i, 1] - y[4]) ** 2))
                ml = min(ml, cL[i])
            mr = np.inf
            for i in range(n_r):
                cR[i] = np.sqrt(np.sum((right_pts[i, 0] - y[6]) ** 2)) + np.sqrt(np.sum((right_pts[i, 1] - y[7]) ** 2))
                mr = min(mr, cR[i])
            if base + mh + ml + mr >= best:
                continue
            ol = np.argsort(cL)
            orr = np.argsort(cR)
            for h in range(n_h):
                if base + cH[h] + ml + mr >= best:
                    continue
                # the first right arm (by cost) compatible with the head bounds every left arm's partner
                r0 = -1
                for q in range(n_r):
                    if not rh[orr[q], h]:
                        r0 = orr[q]
                        break
                if r0 < 0:
                    continue
                for p in range(n_l):
                    li = ol[p]
                    if base + cH[h] + cL[li] + cR[r0] >= best:
                        break
                    if lh[li, h]:
                        continue
                    for q in range(n_r):
                        ri = orr[q]
                        c = base + cH[h] + cL[li] + cR[ri]
                        if c >= best:
                            break
                        if rh[ri, h] or lr[li, ri]:
                            continue
                        best = c
                        break
        out[f] = best / 8.0
    return out


def truth_joints(angles: FloatArray, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """The 8 joints ``(N, 8, 3)`` of frames' angles ``(N, 13)`` with the torso centre at the origin."""
    A = np.asarray(angles, dtype=np.float64).reshape(-1, N_DOF).copy()
    A[:, 0] = wrap_angle(A[:, 0])
    out: FloatArray = forward_kinematics(A, None, body)
    return out


def coverage(
    angles: FloatArray, states: Sequence[FloatArray], factors: ConfigurationFactors, body: BodyModel = DEFAULT_BODY
) -> FloatArray:
    """The Eq. 8 distance (metres) from each frame to its nearest valid library pose, exact.

    Parameters
    ----------
    angles : (N, 13) float array, radians
        The frames (any heading: every library heading is tried).
    states : the library's 13 angle state arrays
    factors : ConfigurationFactors
        The valid set (:func:`services.hypotheses.grid.configuration_factors`).

    Returns
    -------
    (N,) float array, metres; ``inf`` where the library holds no pose.
    """
    Y = truth_joints(angles, body)
    st = list(states)
    rest = rest_pose(body)
    Rs = _torso_rotations(st, factors.tilt_idx[factors.T])
    sy, sz = body.shoulder_offset
    shoulders = np.array([[0.0, sy, sz], [0.0, -sy, sz]])

    def local(cols: tuple[int, ...], idx: IntArray, joints: list[int]) -> FloatArray:
        P = np.repeat(rest[None], len(idx), axis=0)
        P[:, 0:3] = 0.0
        for k, c in enumerate(cols):
            P[:, c] = st[c][idx[:, k]]
        out: FloatArray = forward_kinematics(P, None, body)[:, joints]
        return out

    head_pts = local(HEAD, factors.head_idx[factors.H], [1])[:, 0]
    left_pts = local(ARM_LEFT, factors.l_idx[factors.L], [3, 4])
    right_pts = local(ARM_RIGHT, factors.r_idx[factors.R], [6, 7])
    if min(len(Rs), len(head_pts), len(left_pts), len(right_pts)) == 0:
        return np.full(len(Y), np.inf)
    return _nearest_kernel(
        np.ascontiguousarray(Y),
        np.ascontiguousarray(Rs),
        shoulders,
        np.ascontiguousarray(head_pts),
        np.ascontiguousarray(left_pts),
        np.ascontiguousarray(right_pts),
        np.ascontiguousarray(factors.lh),
        np.ascontiguousarray(factors.rh),
        np.ascontiguousarray(factors.lr),
    )


def coverage_reference(angles: FloatArray, grid: PoseGrid, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """:func:`coverage` by brute force over every pose of a materialised grid (small grids only)."""
    Y = truth_joints(angles, body)
    J = forward_kinematics(grid.poses(np.arange(grid.n_poses)), None, body)
    d = np.linalg.norm(J[None] - Y[:, None], axis=-1).mean(axis=-1)
    out: FloatArray = d.min(axis=1)
    return out


def summarise(distances: FloatArray, thresholds_cm: Sequence[float] = (5.0, 10.0)) -> Mapping[str, float]:
    """Frames within each threshold (fractions), the mean and the 95th percentile of the distance (cm)."""
    d = np.asarray(distances, dtype=np.float64) * 100.0
    out = {f"within_{t:g}cm": float(np.mean(d <= t)) for t in thresholds_cm}
    out["mean_cm"] = float(np.mean(d))
    out["p95_cm"] = float(np.percentile(d, 95))
    out["frames"] = float(len(d))
    return out


__all__ = [
    "ARM_RULES",
    "LEARNED",
    "Occupancy",
    "Rule",
    "arm_rule_removes",
    "canonical_arm_states",
    "coverage",
    "coverage_reference",
    "fit_occupancy",
    "left_arm_joints",
    "nearest_states",
    "occupancy_from_dict",
    "pruning_masks",
    "summarise",
    "truth_joints",
]
