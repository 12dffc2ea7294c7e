"""Acclaim ASF (skeleton) and AMC (motion) reader, as used by the CMU motion-capture database.

Each ASF bone has a ``direction`` and ``length`` (in the world frame of the rest pose), an
``axis`` (its local frame, Euler angles with an order such as ``XYZ``) and ``dof`` (the rotation
channels the AMC gives it). Forward kinematics follows the Acclaim definition::

    M_bone = M_parent C R_motion C^-1,     end = start + length * M_bone direction

with ``C`` the bone's axis rotation and ``R_motion`` the AMC rotation composed in the axis order
(for ``XYZ``: ``Rz Ry Rx``). Lengths are in ``:units length`` (CMU: 0.45, meaning a file unit is
1/0.45 inch); angles in degrees unless ``:units angle rad``.

A joint of the resulting :class:`~services.motion.skeleton.MocapClip` is the *start* of the bone
of that name (``lhumerus`` is the shoulder, ``lradius`` the elbow); leaf bones add an
``"<bone>_end"`` joint at their end.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.motion.skeleton import MocapClip, euler_matrices, skeleton_span, to_world

FloatArray = NDArray[np.float64]

CMU_FPS = 120.0
"""Frame rate of the CMU database's AMC files (the format does not state it)."""


@dataclass
class AsfBone:
    name: str
    direction: FloatArray
    length: float
    axis: FloatArray
    axis_order: str
    dof: tuple[str, ...]
    parent: str = "root"
    children: list[str] = field(default_factory=list)


@dataclass
class AsfSkeleton:
    """A parsed ASF file (file units)."""

    bones: dict[str, AsfBone]
    root_order: tuple[str, ...]
    root_axis: str
    root_position: FloatArray
    root_orientation: FloatArray
    length_unit: float
    degrees: bool


def _euler_fixed(angles_rad: FloatArray, order: str) -> FloatArray:
    """Rotations about fixed axes applied in ``order`` (first letter first): ``R = R_last ... R_first``."""
    return euler_matrices(angles_rad[..., ::-1], order.lower()[::-1])


def parse_asf(text: str, where: str = "ASF") -> AsfSkeleton:
    """Parse an ASF skeleton.

    Raises
    ------
    ValueError
        Naming ``where`` and the problem.
    """
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    bones: dict[str, AsfBone] = {}
    root_order: tuple[str, ...] = ("TX", "TY", "TZ", "RX", "RY", "RZ")
    root_axis = "XYZ"
    root_position = np.zeros(3)
    root_orientation = np.zeros(3)
    length_unit = 1.0
    degrees = True
    section = ""
    current: dict[str, list[str]] | None = None
    in_limits = False
    for ln in lines:
        if ln.startswith(":"):
            parts = ln.split()
            section = parts[0][1:].lower()
            continue
        words = ln.split()
        key = words[0].lower()
        if section == "units":
            if key == "length":
                length_unit = float(words[1])
            elif key == "angle":
                degrees = words[1].lower().startswith("deg")
        elif section == "root":
            if key == "order":
                root_order = tuple(w.upper() for w in words[1:])
            elif key == "axis":
                root_axis = words[1].upper()
            elif key == "position":
                root_position = np.array([float(w) for w in words[1:4]])
            elif key == "orientation":
                root_orientation = np.array([float(w) for w in words[1:4]])
        elif section == "bonedata":
            if key == "begin":
                current = {}
                in_limits = False
            elif key == "end":
                if current is None or "name" not in current:
                    raise ValueError(f"{where}: a bone without a name")
                try:
                    axis_words = current.get("axis", ["0", "0", "0", "XYZ"])
                    bone = AsfBone(
                        name=current["name"][0],
                        direction=np.array([float(w) for w in current["direction"][:3]]),
                        length=float(current["length"][0]),
                        axis=np.array([float(w) for w in axis_words[:3]]),
                        axis_order=(axis_words[3] if len(axis_words) > 3 else "XYZ").upper(),
                        dof=tuple(w.lower() for w in current.get("dof", [])),
                    )
                except (KeyError, ValueError, IndexError):
                    raise ValueError(f"{where}: bone {current['name'][0]!r} needs direction, length and axis") from None
                norm = float(np.linalg.norm(bone.direction))
                if norm > 0:
                    bone.direction = bone.direction / norm
                bones[bone.name] = bone
                current = None
            elif current is not None:
                if key == "limits":
                    in_limits = True
                elif in_limits and ln.startswith("("):
                    pass
                else:
                    in_limits = False
                    current[key] = words[1:]
        elif section == "hierarchy":
            if key in ("begin", "end"):
                continue
            parent = words[0]
            for child in words[1:]:
                if child not in bones:
                    raise ValueError(f"{where}: hierarchy names unknown bone {child!r}")
                bones[child].parent = parent
                if parent != "root":
                    if parent not in bones:
                        raise ValueError(f"{where}: hierarchy names unknown bone {parent!r}")
                    bones[parent].children.append(child)
    if not bones:
        raise ValueError(f"{where}: no bones found (is this an ASF file?)")
    return AsfSkeleton(
        bones=bones,
        root_order=root_order,
        root_axis=root_axis,
        root_position=root_position,
        root_orientation=root_orientation,
        length_unit=length_unit,
        degrees=degrees,
    )


def parse_amc(text: str, where: str = "AMC") -> tuple[list[dict[str, list[float]]], bool | None]:
    """Parse AMC frames: a list of ``{bone: values}`` and whether it says ``:DEGREES`` (or ``:RADIANS``)."""
    frames: list[dict[str, list[float]]] = []
    degrees: bool | None = None
    current: dict[str, list[float]] | None = None
    for raw in text.splitlines():
        ln = raw.split("#", 1)[0].strip()
        if not ln:
            continue
        if ln.startswith(":"):
            if ln.upper().startswith(":DEG"):
                degrees = True
            elif ln.upper().startswith(":RAD"):
                degrees = False
            continue
        words = ln.split()
        if len(words) == 1 and words[0].isdigit():
            current = {}
            frames.append(current)
            continue
        if current is None:
            raise ValueError(f"{where}: bone values before the first frame number")
        try:
            current[words[0]] = [float(w) for w in words[1:]]
        except ValueError:
            raise ValueError(f"{where}: non-numeric values for {words[0]!r}") from None
    if not frames:
        raise ValueError(f"{where}: no frames found (is this an AMC file?)")
    return frames, degrees


def asf_amc_kinematics(
    skel: AsfSkeleton, frames: list[dict[str, list[float]]], degrees: bool
) -> tuple[tuple[str, ...], tuple[int, ...], FloatArray, FloatArray, FloatArray]:
    """Forward kinematics in file units and axes.

    Returns
    -------
    names, parents, offsets (J, 3), positions (F, J, 3), rotations (F, J, 3, 3)
    """
    F = len(frames)
    to_rad = np.pi / 180.0 if degrees else 1.0
    order = ["root"]
    queue = [b for b in skel.bones.values() if b.parent == "root"]
    while queue:
        b = queue.pop(0)
        order.append(b.name)
        queue.extend(skel.bones[c] for c in b.children)
    names: list[str] = []
    parents: list[int] = []
    offsets: list[FloatArray] = []
    start_index: dict[str, int] = {}
    bone_rot: dict[str, FloatArray] = {}
    bone_end: dict[str, FloatArray] = {}
    positions: list[FloatArray] = []
    rotations: list[FloatArray] = []

    root_vals = np.array([fr.get("root", [0.0] * 6) for fr in frames], dtype=np.float64)
    if root_vals.shape[1] < len(skel.root_order):
        raise ValueError("AMC root has fewer values than the ASF root order names")
    t = np.zeros((F, 3))
    r = np.zeros((F, 3))
    for k, ch in enumerate(skel.root_order):
        (t if ch[0] == "T" else r)[:, "XYZ".index(ch[1])] = root_vals[:, k]
    C = _euler_fixed(np.deg2rad(skel.root_orientation) if skel.degrees else skel.root_orientation, skel.root_axis)
    Rm = _euler_fixed(r * to_rad, skel.root_axis)
    root_R = C @ Rm @ C.T
    root_pos = t + skel.root_position
    names.append("root")
    parents.append(-1)
    offsets.append(np.zeros(3))
    positions.append(root_pos)
    rotations.append(root_R)
    start_index["root"] = 0
    bone_rot["root"] = root_R
    bone_end["root"] = root_pos
    for name in order[1:]:
        b = skel.bones[name]
        ang = np.zeros((F, 3))
        for k, d in enumerate(b.dof):
            vals = np.array([fr.get(name, [0.0] * len(b.dof))[k] for fr in frames])
            ang[:, "xyz".index(d[1])] = vals
        Cb = _euler_fixed(np.deg2rad(b.axis) if skel.degrees else b.axis, b.axis_order)
        Rb = _euler_fixed(ang * to_rad, b.axis_order)
        M = bone_rot[b.parent] @ Cb @ Rb @ Cb.T
        start = bone_end[b.parent]
        end = start + b.length * np.einsum("fij,j->fi", M, b.direction)
        start_index[name] = len(names)
        names.append(name)
        parents.append(start_index[b.parent])
        parent_bone = skel.bones.get(b.parent)
        offsets.append(parent_bone.direction * parent_bone.length if parent_bone else np.zeros(3))
        positions.append(start)
        rotations.append(M)
        bone_rot[name] = M
        bone_end[name] = end
        if not b.children:
            names.append(f"{name}_end")
            parents.append(start_index[name])
            offsets.append(b.direction * b.length)
            positions.append(end)
            rotations.append(M)
    return (
        tuple(names),
        tuple(parents),
        np.asarray(offsets),
        np.stack(positions, axis=1),
        np.stack(rotations, axis=1),
    )


def find_asf(amc: str | os.PathLike[str]) -> Path:
    """The ASF skeleton of an AMC file: ``NN.asf`` for ``NN_MM.amc``, ``NN_MM.asf``, or the only ``.asf`` beside it."""
    p = Path(amc)
    subject = p.stem.split("_")[0]
    for cand in (p.with_name(f"{subject}.asf"), p.with_suffix(".asf")):
        if cand.is_file():
            return cand
    others = sorted(p.parent.glob("*.asf"))
    if len(others) == 1:
        return others[0]
    raise ValueError(f"{p}: no ASF skeleton found beside it (expected {subject}.asf)")


def read_asf_amc(asf: str | os.PathLike[str], amc: str | os.PathLike[str], fps: float = CMU_FPS) -> MocapClip:
    """Read an ASF skeleton and AMC motion as a :class:`MocapClip` (metres, z up)."""
    asf_p, amc_p = Path(asf), Path(amc)
    for q in (asf_p, amc_p):
        if not q.is_file():
            raise ValueError(f"{q}: no such file")
    skel = parse_asf(asf_p.read_text(encoding="utf-8", errors="replace"), str(asf_p))
    frames, amc_deg = parse_amc(amc_p.read_text(encoding="utf-8", errors="replace"), str(amc_p))
    degrees = skel.degrees if amc_deg is None else amc_deg
    names, parents, offsets, pos, rot = asf_amc_kinematics(skel, frames, degrees)
    # ":units length L" means a file unit is 1/L inch (CMU: L = 0.45); where that gives no
    # plausible stature the file means something else, and the unit is detected instead
    scale: float | None = 0.0254 / skel.length_unit
    span = skeleton_span(pos, parents) * (scale or 0.0)
    if not 1.0 < span < 3.0:
        scale = None
    return to_world(amc_p.stem, "asf/amc", names, parents, offsets, pos, rot, fps, unit_scale=scale)
