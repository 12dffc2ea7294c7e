"""Retargeting motion capture to the 13-DOF upper-body model plus root, and to a full-body track.

The capture skeleton's joints are found by name (:data:`JOINT_ALIASES` covers Bandai Namco's,
CMU's BVH and CMU's ASF naming, and the common Mixamo-like names). Angles are computed from joint
*positions*, so rest-pose conventions, rotation orders and bone axes of the file do not matter:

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
"""

from __future__ import annotations

import re

import numpy as np
from numpy.typing import NDArray

from services.body.model import rot_x, rot_y
from services.motion.skeleton import MocapClip
from services.motion.track import BodyMotion, clamp_to_limits, resample

FloatArray = NDArray[np.float64]

TORSO_CENTRE_FRACTION = 0.52
"""Where the torso centre lies from the hip-joint centre (0) to the base of the neck (1): the
model's proportions (hips 0.27 m below the centre, neck base 0.25 m above)."""

_SIDE_WORDS = {"l": ("l", "left"), "r": ("r", "right")}

JOINT_ALIASES: dict[str, tuple[str, ...]] = {
    "shoulder": ("upperarm", "arm", "humerus"),
    "elbow": ("lowerarm", "forearm", "radius", "elbow"),
    "wrist": ("wrist", "hand"),
    "hip": ("upperleg", "upleg", "femur", "thigh", "hip"),
    "knee": ("lowerleg", "leg", "tibia", "calf", "shin", "knee"),
    "ankle": ("foot", "ankle"),
    "toe": ("toes", "toebase", "toe"),
}
"""Base names of sided joints; a file's name matches with a side word (``l``/``left``,
``r``/``right``) before or after it, separated or not (``UpperArm_L``, ``LeftArm``, ``lhumerus``)."""

_CENTRAL: dict[str, tuple[str, ...]] = {"neck": ("neck", "lowerneck", "neck_01", "neck01"), "head": ("head",)}


def _clean(name: str) -> str:
    return name.split(":")[-1].split("|")[-1].lower()


def find_joints(clip: MocapClip) -> dict[str, int]:
    """Indices of the joints retargeting needs, by semantic name.

    Returns a dict with ``neck, head, head_top`` and ``{l,r}_{shoulder,elbow,wrist,hand_tip,hip,knee,
    ankle,toe}``.

    Raises
    ------
    ValueError
        Naming the clip and the joints that could not be found.
    """
    names = [_clean(n) for n in clip.joint_names]
    found: dict[str, int] = {}
    for side, words in _SIDE_WORDS.items():
        for sem, bases in JOINT_ALIASES.items():
            for base in bases:
                pats = [rf"^{w}[_\.\- ]?{base}$" for w in words] + [rf"^{base}[_\.\- ]?{w}$" for w in words]
                idx = next((i for i, n in enumerate(names) if any(re.match(p, n) for p in pats)), None)
                if idx is not None:
                    found[f"{side}_{sem}"] = idx
                    break
    for sem, cands in _CENTRAL.items():
        idx = next((names.index(c) for c in cands if c in names), None)
        if idx is not None:
            found[sem] = idx
    missing = [
        k
        for k in (
            "neck",
            "head",
            *(f"{s}_{j}" for s in "lr" for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe")),
        )
        if k not in found
    ]
    if missing:
        raise ValueError(
            f"{clip.name}: cannot find joints {', '.join(missing)} in the skeleton "
            f"(joints: {', '.join(clip.joint_names)})"
        )
    children: dict[int, list[int]] = {}
    for j, p in enumerate(clip.parents):
        children.setdefault(p, []).append(j)

    def tip(j: int) -> int:
        # follow the first child chain to its end: the end site beyond a joint
        while children.get(j):
            j = children[j][0]
        return j

    found["head_top"] = tip(found["head"])
    found["l_hand_tip"] = tip(found["l_wrist"])
    found["r_hand_tip"] = tip(found["r_wrist"])
    return found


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


def retarget(clip: MocapClip, fps: float = 20.0) -> BodyMotion:
    """Retarget a motion-capture clip to a :class:`~services.motion.track.BodyMotion` at ``fps``.

    Raises
    ------
    ValueError
        If the skeleton lacks a needed joint (the message names it).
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
    )


def torso_centre(motion_pelvis: FloatArray, neck: FloatArray) -> FloatArray:
    """The torso centre ``(F, 3)`` between the hip-joint centre and the base of the neck."""
    out: FloatArray = motion_pelvis + TORSO_CENTRE_FRACTION * (neck - motion_pelvis)
    return out


__all__ = ["JOINT_ALIASES", "TORSO_CENTRE_FRACTION", "find_joints", "resample", "retarget", "torso_centre"]
