"""BVH (Biovision hierarchy) reader.

Handles the dialects in ``shared/data/mocap``: Bandai Namco's (22 joints, 6 channels on every
joint in the order Xpos Ypos Zpos Zrot Xrot Yrot, centimetres, y up, bones along local x) and
CMU's (31 joints, 6 channels on the root and 3 elsewhere in the order Zrot Yrot Xrot, 1/0.45 inch
units, y up), and any other file following the format: rotations compose in channel order
(``R = R_c1 R_c2 R_c3``), a joint's position channels replace its offset on the axes they name.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.motion.skeleton import MocapClip, euler_matrices, to_world

FloatArray = NDArray[np.float64]

_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class BvhFile:
    """The raw content of a BVH file (file units and axes).

    Attributes
    ----------
    joint_names : tuple of str
        Joints in file order; end sites are named ``"<parent>_end"``.
    parents : tuple of int
    offsets : (J, 3) float array
    channels : tuple of tuple of str
        Channel names of each joint (empty for end sites).
    frame_time : float, seconds
    motion : (F, C) float array
        Channel values, degrees for rotations.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: FloatArray
    channels: tuple[tuple[str, ...], ...]
    frame_time: float
    motion: FloatArray


def parse_bvh(text: str, where: str = "BVH") -> BvhFile:
    """Parse the text of a BVH file.

    Raises
    ------
    ValueError
        Naming ``where`` and the first problem found.
    """
    tokens = text.split()
    pos = 0

    def take() -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise ValueError(f"{where}: unexpected end of file in the hierarchy")
        tok = tokens[pos]
        pos += 1
        return tok

    def number() -> float:
        tok = take()
        try:
            return float(tok)
        except ValueError:
            raise ValueError(f"{where}: expected a number, got {tok!r}") from None

    if take().upper() != "HIERARCHY":
        raise ValueError(f"{where}: not a BVH file (it must start with HIERARCHY)")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    stack: list[int] = []
    kind = take()
    if kind.upper() != "ROOT":
        raise ValueError(f"{where}: expected ROOT after HIERARCHY, got {kind!r}")
    pending_name = take()
    pending_end = False
    while True:
        if take() != "{":
            raise ValueError(f"{where}: expected '{{' after joint {pending_name!r}")
        parent = stack[-1] if stack else -1
        idx = len(names)
        names.append(pending_name if not pending_end else f"{names[parent]}_end")
        parents.append(parent)
        if take().upper() != "OFFSET":
            raise ValueError(f"{where}: joint {names[idx]!r} needs an OFFSET")
        offsets.append([number(), number(), number()])
        chans: tuple[str, ...] = ()
        if not pending_end and tokens[pos].upper() == "CHANNELS":
            take()
            n = int(number())
            chans = tuple(take() for _ in range(n))
            bad = [c for c in chans if c not in _CHANNELS]
            if bad:
                raise ValueError(f"{where}: joint {names[idx]!r} has unknown channels {bad}")
        channels.append(chans)
        stack.append(idx)
        # children or close
        while True:
            tok = take()
            if tok == "}":
                stack.pop()
                if not stack:
                    break
                continue
            up = tok.upper()
            if up == "JOINT":
                pending_name, pending_end = take(), False
                break
            if up == "END":
                take()  # "Site"
                pending_name, pending_end = "", True
                break
            raise ValueError(f"{where}: unexpected {tok!r} in the hierarchy")
        if not stack:
            break
    if pos >= len(tokens) or tokens[pos].upper() != "MOTION":
        raise ValueError(f"{where}: MOTION section missing after the hierarchy")
    pos += 1
    if take().rstrip(":").lower() != "frames":
        raise ValueError(f"{where}: expected 'Frames:' after MOTION")
    n_frames = int(number())
    if take().lower() != "frame" or take().rstrip(":").lower() != "time":
        raise ValueError(f"{where}: expected 'Frame Time:' after the frame count")
    frame_time = number()
    if not frame_time > 0:
        raise ValueError(f"{where}: Frame Time must be positive, got {frame_time}")
    n_channels = sum(len(c) for c in channels)
    try:
        values = np.array(tokens[pos:], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{where}: the MOTION section holds something that is not a number") from None
    if n_frames <= 0 or values.size < n_frames * n_channels:
        raise ValueError(f"{where}: expected {n_frames} frames of {n_channels} channels, found {values.size} values")
    motion = values[: n_frames * n_channels].reshape(n_frames, n_channels)
    return BvhFile(
        joint_names=tuple(names),
        parents=tuple(parents),
        offsets=np.asarray(offsets, dtype=np.float64),
        channels=tuple(channels),
        frame_time=float(frame_time),
        motion=motion,
    )


def forward_kinematics(bvh: BvhFile) -> tuple[FloatArray, FloatArray]:
    """Global joint positions ``(F, J, 3)`` and orientations ``(F, J, 3, 3)`` in file units and axes."""
    F = bvh.motion.shape[0]
    J = len(bvh.joint_names)
    pos = np.zeros((F, J, 3))
    rot = np.zeros((F, J, 3, 3))
    col = 0
    for j in range(J):
        chans = bvh.channels[j]
        local_t = np.broadcast_to(bvh.offsets[j], (F, 3)).copy()
        rot_axes = ""
        rot_cols = []
        for k, c in enumerate(chans):
            if c.endswith("position"):
                local_t[:, "XYZ".index(c[0])] = bvh.motion[:, col + k]
            else:
                rot_axes += c[0].lower()
                rot_cols.append(col + k)
        col += len(chans)
        local_R = (
            euler_matrices(np.deg2rad(bvh.motion[:, rot_cols]), rot_axes)
            if rot_axes
            else np.broadcast_to(np.eye(3), (F, 3, 3))
        )
        p = bvh.parents[j]
        if p < 0:
            pos[:, j] = local_t
            rot[:, j] = local_R
        else:
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
            rot[:, j] = rot[:, p] @ local_R
    return pos, rot


def read_bvh(path: str | os.PathLike[str]) -> MocapClip:
    """Read a BVH file as a :class:`MocapClip` (metres, z up; unit and up axis detected)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file") from None
    bvh = parse_bvh(text, str(p))
    pos, rot = forward_kinematics(bvh)
    return to_world(p.stem, "bvh", bvh.joint_names, bvh.parents, bvh.offsets, pos, rot, 1.0 / bvh.frame_time)
