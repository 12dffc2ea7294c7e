"""The discretised pose space of the exemplar library (paper section 3.4).

Every joint angle takes one of a few states; the library's poses are the plausible, collision-free
combinations. The torso turn about the body axis (``torso_phi``) is *view-relative* here: the
library is rendered from one viewing azimuth, and a pose with ``torso_phi = phi`` seen from that
azimuth looks like the world pose ``phi + a`` seen from a camera at azimuth ``a``.

Factorisation
-------------
Plausibility and self-collision do not depend on the torso's orientation (``torso_phi``,
``torso_theta``, ``torso_psi`` turn every part rigidly), so the valid poses are exactly
``phi states x valid body configurations``, where a *body configuration* fixes the other 12 angles.
Pose ``p`` is phi state ``p // n_configs`` with configuration ``p % n_configs``: poses of the same
joint angles under another heading are found by arithmetic, which the cross-view look-up needs.

Collision pairs (:data:`services.body.model.COLLISION_PAIRS`) involve at most two of the groups
left arm, right arm and head (neck and head move with the head angles; the torso with none), so
the collision test over all combinations is done per factor: each arm alone, the head alone, each
arm with the head, and the two arms together. :func:`body_configurations` is tested against
:func:`services.body.model.self_collisions` on full poses.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.body.model import (
    COLLISION_PAIRS,
    DEFAULT_BODY,
    N_DOF,
    PART_NAMES,
    POSE_NAMES,
    BodyModel,
    anatomically_plausible,
    part_transforms,
)
from services.body.superquadric import inside_outside, surface_points

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ARM_LEFT = (3, 4, 5, 6)
ARM_RIGHT = (7, 8, 9, 10)
HEAD = (11, 12)
TORSO_TILT = (1, 2)

StateSpec = int | tuple[float, ...]
"""States of one angle: a count (evenly spaced between the joint limits, both included; a count of
1 is the rest angle 0 clipped to the limits) or explicit angles in degrees."""


def angle_states(spec: StateSpec, index: int, limits: FloatArray) -> FloatArray:
    """The angles (radians) one spec stands for.

    Parameters
    ----------
    spec : int or tuple of float
        See :data:`StateSpec`. For ``torso_phi`` (index 0) only a count is allowed: that many
        headings evenly spaced over 360 degrees, starting at 0.
    index : int
        Angle index in :data:`services.body.model.POSE_NAMES`.
    limits : (13, 2) float array, radians

    Raises
    ------
    ValueError
        On a non-positive count or explicit angles outside the joint limits.
    """
    name = POSE_NAMES[index]
    if isinstance(spec, bool):
        raise ValueError(f"states of {name} must be a count or a tuple of degrees, got {spec!r}")
    if isinstance(spec, int):
        if spec < 1:
            raise ValueError(f"states of {name} must be a positive count, got {spec}")
        if index == 0:
            return np.arange(spec, dtype=np.float64) * (2 * np.pi / spec)
        lo, hi = limits[index]
        if spec == 1:
            return np.array([float(np.clip(0.0, lo, hi))])
        return np.linspace(lo, hi, spec)
    if index == 0:
        raise ValueError(f"torso_phi states must be a count (headings over 360 degrees), got {spec!r}")
    vals = np.deg2rad(np.asarray(spec, dtype=np.float64))
    if vals.ndim != 1 or vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ValueError(f"states of {name} must be a non-empty tuple of degrees, got {spec!r}")
    lo, hi = limits[index]
    if np.any(vals < lo - 1e-9) or np.any(vals > hi + 1e-9):
        raise ValueError(
            f"states of {name} must lie within the joint limits [{np.rad2deg(lo):g}, {np.rad2deg(hi):g}] degrees, "
            f"got {list(spec)}"
        )
    if np.unique(vals).size != vals.size:
        raise ValueError(f"states of {name} must be distinct, got {list(spec)}")
    return vals


def _dependency(part: int) -> str:
    name = PART_NAMES[part]
    if name.startswith("l_"):
        return "L"
    if name.startswith("r_"):
        return "R"
    if name in ("neck", "head"):
        return "H"
    return ""


def _collision_groups() -> dict[str, tuple[tuple[int, int], ...]]:
    groups: dict[str, list[tuple[int, int]]] = {}
    for i, j in COLLISION_PAIRS:
        key = "".join(sorted(set(_dependency(i) + _dependency(j))))
        groups.setdefault(key, []).append((i, j))
    unexpected = set(groups) - {"L", "R", "H", "HL", "HR", "LR"}
    if unexpected:
        raise RuntimeError(f"collision pairs depend on unexpected groups {sorted(unexpected)}")
    return {k: tuple(v) for k, v in groups.items()}


COLLISION_GROUPS = _collision_groups()
"""Collision pairs by the angle groups they depend on (``L``, ``R``, ``H``, ``HL``, ``HR``, ``LR``)."""


def _pair_hits(
    Ta: FloatArray,
    Tb: FloatArray,
    part_a: int,
    part_b: int,
    body: BodyModel,
    tolerance: float,
    samples: tuple[int, int],
) -> NDArray[np.bool_]:
    """Whether parts ``a`` and ``b`` interpenetrate, for ``n`` pairs of part transforms ``(n, 4, 4)``.

    The same test as :func:`services.body.model.self_collisions` on one pair.
    """
    parts = body.parts
    n = Ta.shape[0]
    hit = np.zeros(n, dtype=bool)
    ra, rb = parts[part_a].shape.bounding_radius, parts[part_b].shape.bounding_radius
    near = np.linalg.norm(Ta[:, :3, 3] - Tb[:, :3, 3], axis=1) < ra + rb
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return hit
    for start in range(0, idx.size, 20000):
        sel = idx[start : start + 20000]
        A, B = Ta[sel], Tb[sel]
        collide = np.zeros(sel.size, dtype=bool)
        for (Ts, src), (Td, dst) in (((A, part_a), (B, part_b)), ((B, part_b), (A, part_a))):
            local = surface_points(parts[src].shape, *samples)
            world = np.einsum("nab,pb->npa", Ts[:, :3, :3], local) + Ts[:, None, :3, 3]
            rel = np.einsum("nba,npb->npa", Td[:, :3, :3], world - Td[:, None, :3, 3])
            collide |= (inside_outside(parts[dst].shape, rel) < tolerance).any(axis=1)
        hit[sel] = collide
    return hit


def _group_hits(
    pairs: tuple[tuple[int, int], ...],
    T_first: FloatArray,
    T_second: FloatArray,
    body: BodyModel,
    tolerance: float,
    samples: tuple[int, int],
) -> NDArray[np.bool_]:
    """Any collision among ``pairs``; part ``i`` of a pair is read from ``T_first`` when available there."""
    n = T_first.shape[0]
    hit = np.zeros(n, dtype=bool)
    for i, j in pairs:
        todo = np.flatnonzero(~hit)
        if todo.size == 0:
            break
        Ti, Tj = T_first[todo, i], T_second[todo, j]
        hit[todo] = _pair_hits(Ti, Tj, i, j, body, tolerance, samples)
    return hit


@dataclass(frozen=True)
class BodyConfigurations:
    """The valid body configurations (every angle but ``torso_phi``) of a discretisation.

    Attributes
    ----------
    states : (n_configs, 12) uint8 array or None
        State index of angles 1..12 (``torso_theta`` .. ``head_psi``); ``None`` when only counted.
    n_configs : int
    counts : dict of str to int
        The enumeration's bookkeeping: the full grid, each pruning step, and the result.
    """

    states: NDArray[np.uint8] | None
    n_configs: int
    counts: dict[str, int]


def _factor_poses(columns: tuple[int, ...], values: FloatArray, base: FloatArray) -> FloatArray:
    P = np.repeat(base[None], values.shape[0], axis=0)
    P[:, list(columns)] = values
    return P


@dataclass(frozen=True)
class FactorMasks:
    """States each factor keeps beyond the body model's rules (extra pruning, :mod:`services.hypotheses.pruning`).

    Each mask runs over its factor's product of states in lexicographic order of the angles' state
    indices (the order of :func:`factor_states`): ``tilt`` over (torso_theta, torso_psi), ``head``
    over (head_phi, head_psi), ``left`` and ``right`` over (shoulder phi, theta, psi, elbow).
    """

    tilt: NDArray[np.bool_]
    head: NDArray[np.bool_]
    left: NDArray[np.bool_]
    right: NDArray[np.bool_]


@dataclass(frozen=True)
class ConfigurationFactors:
    """The factorised valid set: kept states per factor and the pairwise collisions between them.

    A body configuration (tilt ``T[t]``, head ``H[h]``, left arm ``L[l]``, right arm ``R[r]``) is
    valid exactly when ``lh[l, h]``, ``rh[r, h]`` and ``lr[l, r]`` are all False.

    Attributes
    ----------
    tilt_idx, head_idx, l_idx, r_idx : (n, k) int arrays
        Each factor's full product of state indices (:func:`factor_states`).
    T, H, L, R : int arrays
        Rows of those products that pass the rules, the masks and the factor's own collisions.
    lh, rh, lr : bool arrays ``(len(L), len(H))``, ``(len(R), len(H))``, ``(len(L), len(R))``
        True where the two factors' parts collide.
    counts : dict of str to int
    """

    tilt_idx: IntArray
    head_idx: IntArray
    l_idx: IntArray
    r_idx: IntArray
    T: IntArray
    H: IntArray
    L: IntArray
    R: IntArray
    lh: NDArray[np.bool_]
    rh: NDArray[np.bool_]
    lr: NDArray[np.bool_]
    counts: dict[str, int]


def factor_states(states: list[FloatArray], cols: tuple[int, ...]) -> tuple[IntArray, FloatArray]:
    """The product of the states of angles ``cols``: state indices ``(n, k)`` and angles ``(n, k)``, radians.

    Lexicographic in the state indices (the last angle fastest).
    """
    idx = np.array(list(itertools.product(*[range(len(states[c])) for c in cols])), dtype=np.int64)
    vals = np.stack([states[c][idx[:, k]] for k, c in enumerate(cols)], axis=1)
    return idx, vals


def rest_pose(body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """Every angle at 0 clipped to the joint limits (the pose a factor's angles are set into)."""
    rest = np.zeros(N_DOF)
    for k in range(1, N_DOF):
        rest[k] = float(np.clip(0.0, body.limits[k, 0], body.limits[k, 1]))
    return rest


def configuration_factors(
    states: list[FloatArray],
    body: BodyModel = DEFAULT_BODY,
    tolerance: float = 0.9,
    samples: tuple[int, int] = (9, 12),
    keep: FactorMasks | None = None,
) -> ConfigurationFactors:
    """The plausible, collision-free combinations of angles 1..12, in factorised form.

    Parameters
    ----------
    states : list of 13 float arrays, radians
        The states of each angle (:func:`angle_states`); those of ``torso_phi`` are ignored.
    body : BodyModel
    tolerance, samples
        As in :func:`services.body.model.self_collisions`.
    keep : FactorMasks or None
        Extra pruning, applied after the body model's rules and before the collision test.
    """
    if len(states) != N_DOF:
        raise ValueError(f"need states for all {N_DOF} angles, got {len(states)}")
    rest = rest_pose(body)
    tilt_idx, tilt_val = factor_states(states, TORSO_TILT)
    head_idx, head_val = factor_states(states, HEAD)
    l_idx, l_val = factor_states(states, ARM_LEFT)
    r_idx, r_val = factor_states(states, ARM_RIGHT)
    full = len(tilt_idx) * len(head_idx) * len(l_idx) * len(r_idx)

    tilt_ok = anatomically_plausible(_factor_poses(TORSO_TILT, tilt_val, rest), body)
    head_ok = anatomically_plausible(_factor_poses(HEAD, head_val, rest), body)
    PL = _factor_poses(ARM_LEFT, l_val, rest)
    PR = _factor_poses(ARM_RIGHT, r_val, rest)
    l_ok = anatomically_plausible(PL, body)
    r_ok = anatomically_plausible(PR, body)
    plausible = int(tilt_ok.sum() * head_ok.sum() * l_ok.sum() * r_ok.sum())
    counts = {"grid_without_phi": int(full), "plausible_without_phi": plausible}
    if keep is not None:
        for name, ok, n in (
            ("tilt", tilt_ok, len(tilt_idx)),
            ("head", head_ok, len(head_idx)),
            ("left", l_ok, len(l_idx)),
            ("right", r_ok, len(r_idx)),
        ):
            mask = np.asarray(getattr(keep, name), dtype=bool)
            if mask.shape != (n,):
                raise ValueError(f"FactorMasks.{name} must have shape ({n},) for these states, got {mask.shape}")
            ok &= mask
        counts["kept_without_phi"] = int(tilt_ok.sum() * head_ok.sum() * l_ok.sum() * r_ok.sum())

    PH = _factor_poses(HEAD, head_val, rest)
    L0, R0, H0 = np.flatnonzero(l_ok), np.flatnonzero(r_ok), np.flatnonzero(head_ok)
    TL = part_transforms(PL[L0], None, body)
    TR = part_transforms(PR[R0], None, body)
    TH = part_transforms(PH[H0], None, body)
    g = COLLISION_GROUPS
    lk = ~_group_hits(g.get("L", ()), TL, TL, body, tolerance, samples)
    rk = ~_group_hits(g.get("R", ()), TR, TR, body, tolerance, samples)
    hk = ~_group_hits(g.get("H", ()), TH, TH, body, tolerance, samples)
    L, R, H = L0[lk], R0[rk], H0[hk]
    TL, TR, TH = TL[lk], TR[rk], TH[hk]

    def cross(pairs: tuple[tuple[int, int], ...], TA: FloatArray, TB: FloatArray, group_b: str) -> NDArray[np.bool_]:
        """(len(TA), len(TB)) collisions among ``pairs``; parts of ``group_b`` come from TB, the rest from TA."""
        from_b = [p for p in range(len(PART_NAMES)) if _dependency(p) == group_b]
        hit = np.zeros((len(TA), len(TB)), dtype=bool)
        rows = max(1, 200000 // max(1, len(TB)))
        for start in range(0, len(TA), rows):
            a = np.repeat(np.arange(start, min(start + rows, len(TA))), len(TB))
            b = np.tile(np.arange(len(TB)), a.size // max(1, len(TB)))
            T = TA[a]
            T[:, from_b] = TB[b][:, from_b]
            hit[start : start + rows] = _group_hits(pairs, T, T, body, tolerance, samples).reshape(-1, len(TB))
        return hit

    lh = cross(g.get("HL", ()), TL, TH, "H")
    rh = cross(g.get("HR", ()), TR, TH, "H")
    lr = cross(g.get("LR", ()), TL, TR, "R")
    return ConfigurationFactors(
        tilt_idx=tilt_idx,
        head_idx=head_idx,
        l_idx=l_idx,
        r_idx=r_idx,
        T=np.flatnonzero(tilt_ok),
        H=H,
        L=L,
        R=R,
        lh=lh,
        rh=rh,
        lr=lr,
        counts=counts,
    )


def body_configurations(
    states: list[FloatArray],
    body: BodyModel = DEFAULT_BODY,
    tolerance: float = 0.9,
    samples: tuple[int, int] = (9, 12),
    materialise: bool = True,
    keep: FactorMasks | None = None,
) -> BodyConfigurations:
    """Enumerate the plausible, collision-free combinations of angles 1..12.

    Parameters
    ----------
    states : list of 13 float arrays, radians
        The states of each angle (:func:`angle_states`); those of ``torso_phi`` are ignored.
    body : BodyModel
    tolerance, samples
        As in :func:`services.body.model.self_collisions`.
    materialise : bool
        Return the state table; without, only count (for grids too large to hold).
    keep : FactorMasks or None
        Extra pruning (:mod:`services.hypotheses.pruning`), applied after the body model's rules and
        before the collision test; None keeps every state the rules keep.

    Returns
    -------
    BodyConfigurations
        Ordered by torso tilt state, then head state, then left arm state, then right arm state
        (each in the lexicographic order of its angles' state indices).
    """
    f = configuration_factors(states, body, tolerance, samples, keep)
    tilt_idx, head_idx, l_idx, r_idx = f.tilt_idx, f.head_idx, f.l_idx, f.r_idx
    L, R, H, T_ok = f.L, f.R, f.H, f.T
    per_head = []
    n_pairs = 0
    for hk in range(len(H)):
        lv = np.flatnonzero(~f.lh[:, hk])
        rv = np.flatnonzero(~f.rh[:, hk])
        ok = ~f.lr[np.ix_(lv, rv)]
        n_pairs += int(ok.sum())
        if materialise:
            a, b = np.nonzero(ok)
            per_head.append((hk, lv[a], rv[b]))
    n_configs = len(T_ok) * n_pairs
    counts = {
        **f.counts,
        "valid_without_phi": int(n_configs),
        "valid_left_arm": len(L),
        "valid_right_arm": len(R),
        "valid_head": len(H),
        "valid_torso_tilt": len(T_ok),
    }
    if not materialise:
        return BodyConfigurations(states=None, n_configs=n_configs, counts=counts)
    table = np.zeros((n_configs, N_DOF - 1), dtype=np.uint8)
    row = 0
    for t in T_ok:
        for hk, la, rb in per_head:
            m = la.size
            block = table[row : row + m]
            block[:, TORSO_TILT[0] - 1] = tilt_idx[t, 0]
            block[:, TORSO_TILT[1] - 1] = tilt_idx[t, 1]
            block[:, HEAD[0] - 1] = head_idx[H[hk], 0]
            block[:, HEAD[1] - 1] = head_idx[H[hk], 1]
            for k, c in enumerate(ARM_LEFT):
                block[:, c - 1] = l_idx[L[la], k]
            for k, c in enumerate(ARM_RIGHT):
                block[:, c - 1] = r_idx[R[rb], k]
            row += m
    return BodyConfigurations(states=table, n_configs=n_configs, counts=counts)


@dataclass(frozen=True, eq=False)
class PoseGrid:
    """The library's poses: ``n_phi`` view-relative headings times the valid body configurations.

    Attributes
    ----------
    states : tuple of 13 float arrays, radians
        The angle states; ``states[0]`` are the headings ``k * 2 pi / n_phi``.
    configs : (n_configs, 12) uint8 array
        State indices of angles 1..12 of each body configuration.
    """

    states: tuple[FloatArray, ...]
    configs: NDArray[np.uint8]

    @property
    def n_phi(self) -> int:
        return len(self.states[0])

    @property
    def n_configs(self) -> int:
        return int(self.configs.shape[0])

    @property
    def n_poses(self) -> int:
        return self.n_phi * self.n_configs

    @property
    def phi_step(self) -> float:
        """Heading step (radians)."""
        return 2 * np.pi / self.n_phi

    def poses(self, ids: IntArray) -> FloatArray:
        """Angles ``(n, 13)`` (radians, view-relative ``torso_phi``) of pose ids ``(n,)``."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_poses):
            raise ValueError(f"pose ids must lie in [0, {self.n_poses}), got {ids.min()}..{ids.max()}")
        k, b = np.divmod(ids, self.n_configs)
        out = np.empty((ids.size, N_DOF))
        out[:, 0] = self.states[0][k]
        cfg = self.configs[b]
        for j in range(1, N_DOF):
            out[:, j] = self.states[j][cfg[:, j - 1]]
        return out

    def shifted(self, ids: IntArray, shift: int | IntArray) -> IntArray:
        """The pose ids of the same body configurations with the heading turned by ``shift`` states."""
        ids = np.asarray(ids, dtype=np.int64)
        k, b = np.divmod(ids, self.n_configs)
        out: IntArray = ((k + np.asarray(shift, dtype=np.int64)) % self.n_phi) * self.n_configs + b
        return out

    def phi_state(self, ids: IntArray) -> IntArray:
        """The heading state of pose ids."""
        out: IntArray = np.asarray(ids, dtype=np.int64) // self.n_configs
        return out
