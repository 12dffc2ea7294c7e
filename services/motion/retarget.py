"""Retargeting motion capture to the 13-DOF upper-body model plus root, and to a full-body track.

The capture skeleton's joints are found by its structure, names only settling what the tree
leaves open (:mod:`services.motion.structure`), so Bandai Namco's, CMU's BVH and ASF, 3ds Max /
MotionBuilder, Mixamo and unnamed skeletons all work. Angles are computed from joint *positions*,
so rest-pose conventions, rotation orders and bone axes of the file do not matter:

* torso: ``z`` from the hip-joint centre to the base of the neck, ``y`` from the right to the left
  shoulder joint (orthogonalised), ``x = y x z``; decomposed as ``Rz(phi) Ry(theta) Rx(psi)``.
* shoulder ``phi, theta``: the upper-arm direction in the torso frame, inverted from
  ``(sin theta, +-sin phi cos theta, -cos phi cos theta)``; elbow flexion: the angle between upper
  arm and forearm; shoulder twist ``psi``: the direction of the forearm about the upper arm (where
  the elbow is nearly straight the twist is undefined and is interpolated from its neighbours).
* head: the turn ``phi`` from the head joint's orientation, calibrated per clip so that the head
  faces the torso's way on average; the nod ``psi`` from the direction neck -> top of the head.

Angles are clipped to the model's joint limits. The torso centre (the model's root) lies on the
line from the hip-joint centre to the base of the neck at :data:`TORSO_CENTRE_FRACTION` of the way.
Legs are kept as bone directions; see :class:`services.motion.track.BodyMotion`.

The whole captured upper body is kept too (:func:`upper_body`, a
:class:`~services.motion.track.UpperBody`), for actors driven by the capture itself: the world
orientation of the captured abdomen (the mean over the spine joints from the pelvis up to the
chest), chest (where the arms branch), clavicle, head, shoulder, elbow and wrist joints, each
turned by a constant so that
it is the pelvis's (forward, left, up) frame in the clip's *neutral frames* (both upper arms within
:data:`NEUTRAL_ARM_DEG` of hanging, hips-to-neck within :data:`NEUTRAL_TRUNK_DEG` of vertical; all
frames where fewer than a tenth are), and the limb directions as captured. The constant is the
element-wise median over the neutral frames, projected onto a rotation, so a few odd neutral frames
do not move it. Where the files place their joints differently (CMU's ``Neck`` sits at the chest,
Bandai Namco's shoulder joints 10 cm from the midline), the actor keeps its own layout in the
neutral pose and moves it as the capture's joints turn away from theirs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from services.body.model import rot_x, rot_y
from services.motion.skeleton import MocapClip
from services.motion.structure import JOINT_ALIASES, body_joints
from services.motion.track import BodyMotion, UpperBody, clamp_to_limits, resample

FloatArray = NDArray[np.float64]

NEUTRAL_ARM_DEG = 35.0
"""A frame is neutral when both upper arms point within this angle of straight down ..."""
NEUTRAL_TRUNK_DEG = 20.0
"""... and the hips-to-neck direction within this angle of vertical."""

TORSO_CENTRE_FRACTION = 0.52
"""Where the torso centre lies from the hip-joint centre (0) to the base of the neck (1): the
model's proportions (hips 0.27 m below the centre, neck base 0.25 m above)."""


def find_joints(clip: MocapClip) -> dict[str, int]:
    """Indices of the joints retargeting needs, by semantic name.

    Found from the skeleton's structure, names only settling what it leaves open (left and right
    where the names say, twist joints, a hand without branching fingers); see
    :mod:`services.motion.structure`.

    The keys and the refusal are those of :func:`services.motion.structure.body_joints`.
    """
    return body_joints(clip.joint_names, clip.parents, clip.positions, clip.name)


def resample_clip(clip: MocapClip, fps: float) -> tuple[FloatArray, FloatArray]:
    """Joint positions ``(F', J, 3)`` and rotations ``(F', J, 3, 3)`` of ``clip`` at ``fps`` (linear)."""
    n_out = max(1, int(np.floor(clip.duration * fps + 1e-9)))
    t = np.arange(n_out) * (clip.fps / fps)
    i0 = np.clip(np.floor(t).astype(int), 0, clip.n_frames - 1)
    i1 = np.minimum(i0 + 1, clip.n_frames - 1)
    w = t - i0
    pos = clip.positions[i0] * (1 - w)[:, None, None] + clip.positions[i1] * w[:, None, None]
    rot = clip.rotations[i0] * (1 - w)[:, None, None, None] + clip.rotations[i1] * w[:, None, None, None]
    U, _, Vt = np.linalg.svd(rot)
    return pos, U @ Vt


def _unit(v: FloatArray) -> FloatArray:
    out: FloatArray = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    return out


def torso_frames(pelvis: FloatArray, neck: FloatArray, l_shoulder: FloatArray, r_shoulder: FloatArray) -> FloatArray:
    """Torso orientations ``(F, 3, 3)`` (columns forward, left, up) from joint positions ``(F, 3)``."""
    z = _unit(neck - pelvis)
    lat = l_shoulder - r_shoulder
    y = _unit(lat - np.sum(lat * z, axis=1, keepdims=True) * z)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


def torso_angles(R: FloatArray) -> FloatArray:
    """``(phi, theta, psi)`` ``(F, 3)`` with ``R = Rz(phi) Ry(theta) Rx(psi)``; phi unwrapped over frames."""
    theta = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
    phi = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    psi = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    return np.stack([phi, theta, psi], axis=1)


def _fill_unreliable(values: FloatArray, reliable: NDArray[np.bool_]) -> FloatArray:
    if reliable.all():
        return values
    if not reliable.any():
        return np.zeros_like(values)
    idx = np.arange(len(values))
    return np.interp(idx, idx[reliable], values[reliable])


def arm_angles(
    R_torso: FloatArray, shoulder: FloatArray, elbow: FloatArray, wrist: FloatArray, side: float
) -> FloatArray:
    """Shoulder ``(phi, theta, psi)`` and elbow ``theta`` ``(F, 4)`` of one arm (side +1 left, -1 right).

    Parameters
    ----------
    R_torso : (F, 3, 3) float array
    shoulder, elbow, wrist : (F, 3) float arrays, world frame
    """
    d = _unit(np.einsum("fji,fj->fi", R_torso, elbow - shoulder))
    f = _unit(np.einsum("fji,fj->fi", R_torso, wrist - elbow))
    theta = np.arcsin(np.clip(d[:, 0], -1.0, 1.0))
    phi = np.arctan2(side * d[:, 1], -d[:, 2])
    B = rot_x(side * phi) @ rot_y(-theta)
    fl = np.einsum("fji,fj->fi", B, f)
    elbow_theta = np.arccos(np.clip(-fl[:, 2], -1.0, 1.0))
    psi = side * np.arctan2(fl[:, 1], fl[:, 0])
    psi = _fill_unreliable(psi, np.sin(elbow_theta) > 0.25)
    return np.stack([phi, theta, psi, elbow_theta], axis=1)


def head_angles(
    R_torso: FloatArray, head_rot: FloatArray, neck: FloatArray, head_top: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Head turn and nod ``(F,)`` each.

    The head joint's local frame is mapped to the torso's by the rotation that fits best over the
    clip (the head faces the torso's way on average); the turn is the heading of the mapped
    forward axis in the torso frame, the nod the forward tilt of the neck-to-head-top direction.
    """
    M = np.einsum("fji,fjk->ik", head_rot, R_torso)
    U, _, Vt = np.linalg.svd(M)
    C = U @ Vt
    if np.linalg.det(C) < 0:
        U[:, -1] *= -1
        C = U @ Vt
    H = np.einsum("fij,fjk,kl->fil", np.transpose(R_torso, (0, 2, 1)), head_rot, C)
    fwd = H[:, :, 0]
    phi = np.arctan2(fwd[:, 1], fwd[:, 0])
    h = _unit(np.einsum("fji,fj->fi", R_torso, head_top - neck))
    along = h[:, 0] * np.cos(phi) + h[:, 1] * np.sin(phi)
    psi = np.arctan2(along, h[:, 2])
    return phi, psi


def _bones(a: FloatArray, b: FloatArray) -> FloatArray:
    return _unit(b - a)


def _ancestors(parents: tuple[int, ...], j: int) -> list[int]:
    """``j`` and the joints above it, up to the root."""
    out = []
    while j >= 0:
        out.append(j)
        j = parents[j]
    return out


def _common_ancestor(parents: tuple[int, ...], a: int, b: int) -> int:
    above = set(_ancestors(parents, a))
    return next(k for k in _ancestors(parents, b) if k in above)


def _to_rotation(M: FloatArray) -> FloatArray:
    """The rotation nearest to each ``(..., 3, 3)`` matrix (SVD, determinant +1)."""
    U, _, Vt = np.linalg.svd(M)
    U[..., :, -1] *= np.sign(np.linalg.det(U @ Vt))[..., None]
    out: FloatArray = U @ Vt
    return out


def neutral_frames(up_arms: FloatArray, trunk: FloatArray) -> NDArray[np.bool_]:
    """Frames ``(F,)`` whose upper arms ``(F, 2, 3)`` hang and whose trunk ``(F, 3)`` is upright (unit vectors).

    All frames where fewer than a tenth (and fewer than 3) qualify.
    """
    hang = np.all(-up_arms[..., 2] >= np.cos(np.deg2rad(NEUTRAL_ARM_DEG)), axis=1)
    upright = trunk[:, 2] >= np.cos(np.deg2rad(NEUTRAL_TRUNK_DEG))
    ok = hang & upright
    if ok.sum() < max(3, 0.1 * len(ok)):
        return np.ones(len(ok), dtype=bool)
    out: NDArray[np.bool_] = ok
    return out


def calibrated(G: FloatArray, Y: FloatArray, neutral: NDArray[np.bool_]) -> FloatArray:
    """Joint orientations ``G (F, 3, 3)`` turned by the constant that makes them ``Y`` in the neutral frames.

    The constant ``K`` is the element-wise median of ``G^T Y`` over the neutral frames, projected
    onto a rotation; the result is ``G K``.
    """
    K = _to_rotation(np.median(np.einsum("fji,fjk->fik", G[neutral], Y[neutral]), axis=0))
    out: FloatArray = G @ K
    return out


def upper_body(
    parents: tuple[int, ...], j: dict[str, int], pos: FloatArray, rot: FloatArray, pelvis_rot: FloatArray
) -> UpperBody:
    """The captured upper body (see the module's doc) from resampled positions and orientations.

    Parameters
    ----------
    parents : tuple of int
    j : dict
        The body's joints (:func:`find_joints`).
    pos : (F, J, 3) float array, world frame
    rot : (F, J, 3, 3) float array, world orientations of the joints' local frames
    pelvis_rot : (F, 3, 3) float array
        The pelvis frame (forward, left, up; upright).
    """
    chest = _common_ancestor(parents, j["l_shoulder"], j["r_shoulder"])
    pelvis = _common_ancestor(parents, j["l_hip"], j["r_hip"])
    spine = [k for k in _ancestors(parents, chest) if k != chest and pelvis in _ancestors(parents, k)] or [pelvis]
    limbs = np.zeros((pos.shape[0], 2, 3, 3))
    for k, s in enumerate("lr"):
        limbs[:, k, 0] = _bones(pos[:, j[f"{s}_shoulder"]], pos[:, j[f"{s}_elbow"]])
        limbs[:, k, 1] = _bones(pos[:, j[f"{s}_elbow"]], pos[:, j[f"{s}_wrist"]])
        hand = pos[:, j[f"{s}_hand_tip"]] - pos[:, j[f"{s}_wrist"]]
        has_hand = np.linalg.norm(hand, axis=1) > 1e-6
        limbs[:, k, 2] = np.where(has_hand[:, None], _unit(hand), limbs[:, k, 1])
    hips = 0.5 * (pos[:, j["l_hip"]] + pos[:, j["r_hip"]])
    neutral = neutral_frames(limbs[:, :, 0], _unit(pos[:, j["neck"]] - hips))

    def frame_of(k: int) -> FloatArray:
        return calibrated(rot[:, k], pelvis_rot, neutral)

    def clavicle(side: str) -> FloatArray:
        above = parents[j[f"{side}_shoulder"]]
        return frame_of(above if above != chest and above >= 0 else chest)

    arms = np.stack(
        [np.stack([frame_of(j[f"{s}_{b}"]) for b in ("shoulder", "elbow", "wrist")], axis=1) for s in "lr"], axis=1
    )
    return UpperBody(
        abdomen=_to_rotation(np.mean([frame_of(k) for k in spine], axis=0)),
        chest=frame_of(chest),
        clavicles=np.stack([clavicle("l"), clavicle("r")], axis=1),
        head=frame_of(j["head"]),
        limbs=limbs,
        arms=arms,
    )


def retarget(clip: MocapClip, fps: float = 20.0) -> BodyMotion:
    """Retarget a motion-capture clip to a :class:`~services.motion.track.BodyMotion` at ``fps``.

    Raises
    ------
    ValueError
        If the skeleton's arms, legs or head cannot be found (the message names its joints).
    """
    j = find_joints(clip)
    pos, rot = resample_clip(clip, fps)

    def P(name: str) -> FloatArray:
        return pos[:, j[name]]

    pelvis = 0.5 * (P("l_hip") + P("r_hip"))
    Rt = torso_frames(pelvis, P("neck"), P("l_shoulder"), P("r_shoulder"))
    n = pos.shape[0]
    angles = np.zeros((n, 13))
    angles[:, 0:3] = torso_angles(Rt)
    angles[:, 3:7] = arm_angles(Rt, P("l_shoulder"), P("l_elbow"), P("l_wrist"), 1.0)
    angles[:, 7:11] = arm_angles(Rt, P("r_shoulder"), P("r_elbow"), P("r_wrist"), -1.0)
    angles[:, 11], angles[:, 12] = head_angles(Rt, rot[:, j["head"]], P("neck"), P("head_top"))
    angles = clamp_to_limits(angles)

    lat = P("l_hip") - P("r_hip")
    lat[:, 2] = 0.0
    py = _unit(lat)
    pz = np.broadcast_to(np.array([0.0, 0.0, 1.0]), py.shape)
    pelvis_rot = np.stack([np.cross(py, pz), py, pz], axis=2)

    legs = np.zeros((n, 2, 3, 3))
    for k, s in enumerate("lr"):
        legs[:, k, 0] = _bones(P(f"{s}_hip"), P(f"{s}_knee"))
        legs[:, k, 1] = _bones(P(f"{s}_knee"), P(f"{s}_ankle"))
        legs[:, k, 2] = _bones(P(f"{s}_ankle"), P(f"{s}_toe"))
    leg_length = float(
        np.median(np.linalg.norm(P("l_knee") - P("l_hip"), axis=1) + np.linalg.norm(P("l_ankle") - P("l_knee"), axis=1))
    )
    wrists = np.zeros((n, 2))
    for k, s in enumerate("lr"):
        fore = _unit(P(f"{s}_wrist") - P(f"{s}_elbow"))
        hand = P(f"{s}_hand_tip") - P(f"{s}_wrist")
        ok = np.linalg.norm(hand, axis=1) > 1e-6
        cosang = np.clip(np.sum(fore * _unit(hand), axis=1), -1.0, 1.0)
        wrists[:, k] = np.where(ok, np.minimum(np.arccos(cosang), np.deg2rad(60)), 0.0)
    return BodyMotion(
        name=clip.name,
        fps=float(fps),
        angles=angles,
        pelvis=pelvis,
        pelvis_rot=pelvis_rot,
        legs=legs,
        wrists=wrists,
        leg_length=leg_length,
        grounded="clip",
        source=f"{clip.name} ({clip.dialect}, {clip.unit}, {clip.up_axis} up, {clip.fps:g} fps)",
        upper=upper_body(clip.parents, j, pos, rot, pelvis_rot),
    )


def torso_centre(motion_pelvis: FloatArray, neck: FloatArray) -> FloatArray:
    """The torso centre ``(F, 3)`` between the hip-joint centre and the base of the neck."""
    out: FloatArray = motion_pelvis + TORSO_CENTRE_FRACTION * (neck - motion_pelvis)
    return out


__all__ = [
    "JOINT_ALIASES",
    "TORSO_CENTRE_FRACTION",
    "find_joints",
    "resample",
    "retarget",
    "torso_centre",
    "upper_body",
]
