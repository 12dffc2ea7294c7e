"""A job's result as a BVH (Biovision hierarchy) motion file, and reading such a file back.

The hierarchy is the upper-body model's (:mod:`services.body.model`), with the joint angles of the
result's on-line answers as its channels::

    ROOT torso            the torso centre (the result's root); 6 channels
      JOINT neck          the base of the neck; End Site = the head centre
      JOINT l_shoulder    JOINT l_elbow; End Site = the left wrist
      JOINT r_shoulder    JOINT r_elbow; End Site = the right wrist

Axes and units: metres, y up in the same axes as our TRC files (Pose2Sim's: the file's
``(X, Y, Z)`` are the world's ``(y, z, x)``, a proper rotation), which is what Blender's BVH importer
expects by default (forward -Z, up Y). In the rest pose (every channel 0) the person faces the
file's +Z with the arms hanging. Every joint's frame at rest is the file's axes, so each of the
model's rotations is one Euler product of the channels in their written order (BVH's rule
``R = R_c1 R_c2 R_c3``): the torso's ``Rz(phi) Ry(theta) Rx(psi)`` is ``Yrotation Xrotation
Zrotation``, a shoulder's ``Rx(+-phi) Ry(-theta) Rz(+-psi)`` is ``Zrotation Xrotation Yrotation``;
angles in degrees.

The segment offsets are the person's body dimensions, fitted to the result's joints (a linear
least-squares problem once the angles fix the rotations), so a job with any body scale round-trips;
the fit is refused if it does not reproduce the joints within 1 mm.

BVH has no missing values: a frame without an answer for the person holds the nearest earlier
answer (the first answer before it).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.body.model import JOINT_NAMES, POSE_INDEX, POSE_NAMES, BodyModel, forward_kinematics, segment_transforms
from services.io.trc import pose2sim_yup_to_zup, result_tracks, zup_to_pose2sim_yup
from services.motion.bvh import forward_kinematics as bvh_forward_kinematics
from services.motion.bvh import parse_bvh

FloatArray = NDArray[np.float64]

FIT_TOLERANCE_M = 1e-3
"""The largest joint distance the fitted body may leave, metres."""

BVH_JOINTS: dict[str, str] = {
    "torso": "torso",
    "head": "neck_end",
    "l_shoulder": "l_shoulder",
    "l_elbow": "l_elbow",
    "l_wrist": "l_elbow_end",
    "r_shoulder": "r_shoulder",
    "r_elbow": "r_elbow",
    "r_wrist": "r_elbow_end",
}
"""Our 8 joints (:data:`JOINT_NAMES`) as the BVH reader names the hierarchy's joints and end sites."""


def person_angles(
    result_doc: Mapping[str, Any], person: int | None = None
) -> tuple[int, NDArray[np.int64], FloatArray, FloatArray, FloatArray, float]:
    """One person's on-line answers with angles from a result document.

    Parameters
    ----------
    result_doc : dict, the result document
    person : int or None, the person's id; None picks the person with the most answers with a pose

    Returns
    -------
    person : int
    frames : (F,) int array, the result's frame indices
    angles : (F, 13) float array, radians; NaN where the person has no answer
    roots : (F, 3) float array, metres; NaN likewise
    joints : (F, 8, 3) float array, metres, world frame; NaN likewise
    fps : float

    Raises
    ------
    ValueError
        If it is not a result document, holds no pose, or not for ``person``.
    """
    frames, tracks, fps = result_tracks(result_doc)
    if person is None:
        person = max(tracks, key=lambda p: (int(np.isfinite(tracks[p][:, 0, 0]).sum()), -p))
    if person not in tracks:
        raise ValueError(f"the result has no pose for person {person}; it has poses for {sorted(tracks)}")
    angles = np.full((len(frames), len(POSE_NAMES)), np.nan)
    roots = np.full((len(frames), 3), np.nan)
    for k, frame in enumerate(result_doc["frames"]):
        for p in frame.get("people") or ():
            if int(p["id"]) != person or p.get("joints") is None:
                continue
            a = p.get("angles")
            if a is None:
                raise ValueError(f"frame {frame['index']}, person {person}: joints without angles")
            try:
                angles[k] = [a[n] for n in POSE_NAMES]
                roots[k] = p["root"]
            except (KeyError, TypeError, ValueError):
                raise ValueError(
                    f"frame {frame['index']}, person {person}: angles must name the 13 of {', '.join(POSE_NAMES)} "
                    "and root must be 3 numbers"
                ) from None
    return person, frames, angles, roots, tracks[person], fps


def fit_body(angles: FloatArray, roots: FloatArray, joints: FloatArray) -> BodyModel:
    """The body dimensions whose forward kinematics of ``angles`` and ``roots`` give ``joints``.

    Given the angles, every joint is linear in the dimensions (shoulder offsets, neck base, head
    centre, upper and lower arm lengths), so each is a small least-squares problem over all frames.

    Parameters
    ----------
    angles : (N, 13) float array, radians
    roots : (N, 3) float array, metres
    joints : (N, 8, 3) float array, metres, world frame

    Raises
    ------
    ValueError
        If the fitted body leaves a joint farther than :data:`FIT_TOLERANCE_M` (the joints are not
        one body's forward kinematics of the angles).
    """
    T = segment_transforms(angles, roots)  # the rotations do not depend on the dimensions
    R = T[:, :, :3, :3]
    J = np.asarray(joints, dtype=np.float64)
    n = J.shape[0]
    if n == 0:
        raise ValueError("no frames to fit the body to")

    def solve(columns: list[FloatArray], target: FloatArray) -> FloatArray:
        A = np.stack([c.reshape(-1) for c in columns], axis=1)
        sol: FloatArray = np.asarray(np.linalg.lstsq(A, target.reshape(-1), rcond=None)[0], dtype=np.float64)
        return sol

    i = {name: k for k, name in enumerate(JOINT_NAMES)}
    nb, hc = solve([R[:, 0, :, 2], R[:, 1, :, 2]], J[:, i["head"]] - roots)
    rel_l, rel_r = J[:, i["l_shoulder"]] - roots, J[:, i["r_shoulder"]] - roots
    sy, sz = solve(
        [np.concatenate([R[:, 0, :, 1], -R[:, 0, :, 1]]), np.concatenate([R[:, 0, :, 2], R[:, 0, :, 2]])],
        np.concatenate([rel_l, rel_r]),
    )
    (ua,) = solve(
        [np.concatenate([-R[:, 2, :, 2], -R[:, 4, :, 2]])],
        np.concatenate([J[:, i["l_elbow"]] - J[:, i["l_shoulder"]], J[:, i["r_elbow"]] - J[:, i["r_shoulder"]]]),
    )
    (la,) = solve(
        [np.concatenate([-R[:, 3, :, 2], -R[:, 5, :, 2]])],
        np.concatenate([J[:, i["l_wrist"]] - J[:, i["l_elbow"]], J[:, i["r_wrist"]] - J[:, i["r_elbow"]]]),
    )
    try:
        body = BodyModel(
            shoulder_offset=(float(sy), float(sz)),
            neck_base=float(nb),
            head_center=float(hc),
            upper_arm_length=float(ua),
            lower_arm_length=float(la),
        )
    except ValueError as exc:
        raise ValueError(f"the result's joints give no valid body: {exc}") from None
    worst = float(np.linalg.norm(forward_kinematics(angles, roots, body) - J, axis=-1).max())
    if worst > FIT_TOLERANCE_M:
        raise ValueError(
            f"the result's joints are not one body's forward kinematics of its angles (off by up to "
            f"{100 * worst:.1f} cm); a BVH cannot hold them"
        )
    return body


def _hold_nearest(values: FloatArray, answered: NDArray[np.bool_]) -> FloatArray:
    """Rows without an answer take the last answered row before them (the first one before any)."""
    idx = np.where(answered, np.arange(len(answered)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.argmax(answered))
    out: FloatArray = values[idx]
    return out


def _v(x: float, y: float, z: float) -> str:
    """A body-frame vector (x forward, y left, z up) in the file's axes."""
    fx, fy, fz = zup_to_pose2sim_yup([x, y, z])
    return f"{fx:.6f} {fy:.6f} {fz:.6f}"


def write_result_bvh(result_doc: dict[str, Any], *, person: int | None = None) -> str:
    """A job's result as the text of a BVH file (the module docstring says how).

    Parameters
    ----------
    result_doc : dict, the result document (docs/formats.md)
    person : int or None, whose answers; None: the person with the most answers with a pose

    Raises
    ------
    ValueError
        If it is not a result document, holds no pose (a job without a library), or its joints are
        not the body model's forward kinematics of its angles.
    """
    _, _, angles, roots, joints, fps = person_angles(result_doc, person)
    answered: NDArray[np.bool_] = np.asarray(np.isfinite(angles).all(axis=1))
    body = fit_body(angles[answered], roots[answered], joints[answered])
    angles = _hold_nearest(angles, answered)
    roots = _hold_nearest(roots, answered)
    sy, sz = body.shoulder_offset
    ind = "  "
    lines = ["HIERARCHY", "ROOT torso", "{", f"{ind}OFFSET {_v(0, 0, 0)}"]
    lines.append(f"{ind}CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation")
    lines += [f"{ind}JOINT neck", f"{ind}{{", f"{ind * 2}OFFSET {_v(0, 0, body.neck_base)}"]
    lines.append(f"{ind * 2}CHANNELS 3 Yrotation Xrotation Zrotation")
    lines += [f"{ind * 2}End Site", f"{ind * 2}{{", f"{ind * 3}OFFSET {_v(0, 0, body.head_center)}", f"{ind * 2}}}"]
    lines.append(f"{ind}}}")
    for side, sign in (("l", 1.0), ("r", -1.0)):
        lines += [f"{ind}JOINT {side}_shoulder", f"{ind}{{", f"{ind * 2}OFFSET {_v(0, sign * sy, sz)}"]
        lines.append(f"{ind * 2}CHANNELS 3 Zrotation Xrotation Yrotation")
        lines += [f"{ind * 2}JOINT {side}_elbow", f"{ind * 2}{{", f"{ind * 3}OFFSET {_v(0, 0, -body.upper_arm_length)}"]
        lines.append(f"{ind * 3}CHANNELS 3 Zrotation Xrotation Yrotation")
        lines += [f"{ind * 3}End Site", f"{ind * 3}{{", f"{ind * 4}OFFSET {_v(0, 0, -body.lower_arm_length)}"]
        lines += [f"{ind * 3}}}", f"{ind * 2}}}", f"{ind}}}"]
    lines.append("}")
    n = angles.shape[0]
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / fps:.8f}"]
    deg = np.rad2deg(angles)
    a = {name: deg[:, k] for name, k in POSE_INDEX.items()}
    zero = np.zeros(n)
    root_file = zup_to_pose2sim_yup(roots)
    columns = [root_file[:, 0], root_file[:, 1], root_file[:, 2], a["torso_phi"], a["torso_theta"], a["torso_psi"]]
    columns += [a["head_phi"], a["head_psi"], zero]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        columns += [sign * a[f"{side}_shoulder_phi"], -a[f"{side}_shoulder_theta"], sign * a[f"{side}_shoulder_psi"]]
        columns += [zero, -a[f"{side}_elbow_theta"], zero]
    motion = np.stack(columns, axis=1)
    lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
    return "\n".join(lines) + "\n"


def read_result_bvh(text: str, where: str = "BVH") -> tuple[FloatArray, float]:
    """Our 8 joints from a BVH file written by :func:`write_result_bvh`, by the BVH forward kinematics.

    Returns
    -------
    joints : (F, 8, 3) float array, metres, world frame (z up)
    fps : float

    Raises
    ------
    ValueError
        If the file is not BVH or lacks a joint of the hierarchy (:data:`BVH_JOINTS`).
    """
    bvh = parse_bvh(text, where)
    missing = [b for b in BVH_JOINTS.values() if b not in bvh.joint_names]
    if missing:
        raise ValueError(f"{where}: not a posetrellis result BVH: no joint {', '.join(missing)}")
    pos, _ = bvh_forward_kinematics(bvh)
    cols = [bvh.joint_names.index(BVH_JOINTS[j]) for j in JOINT_NAMES]
    return pose2sim_yup_to_zup(pos[:, cols]), 1.0 / bvh.frame_time
