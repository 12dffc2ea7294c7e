"""Motion-capture clips in one form, whatever file they came from.

A :class:`MocapClip` holds the world positions and orientations of every joint of a capture
skeleton, per frame, already converted to the posetrellis world convention (metres, z up). The
readers (:mod:`services.motion.bvh`, :mod:`services.motion.asf_amc`) produce file-unit, file-axis
forward kinematics; :func:`to_world` detects the length unit and the up axis and converts.
:func:`services.motion.clips.load_clip` picks the reader by the file's suffix (this module imports
neither reader, so that both can import it).

Unit detection: the skeleton's span (the diagonal of its joints' bounding box, median over
frames) is compared with a typical adult's stature (1.7 m) for each candidate unit (metres,
centimetres, millimetres, inches and the CMU ASF unit of 1/0.45 inch); the unit whose span lies
closest in log scale wins. Up axis: the
file axis along which the head lies above the median joint on average over the clip (the head by
name, else by the skeleton's structure).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.motion.structure import head_joint

FloatArray = NDArray[np.float64]

UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,
}
"""Candidate length units, metres per file unit."""

_TYPICAL_STATURE = 1.7


@dataclass(frozen=True)
class MocapClip:
    """A motion-capture clip in world coordinates.

    Attributes
    ----------
    name : str
        The file's stem.
    dialect : str
        ``"bvh"`` or ``"asf/amc"``.
    joint_names : tuple of str
        Joint names as in the file (end sites get ``"<parent>_end"``; for ASF/AMC a joint is the
        start of the bone of that name).
    parents : tuple of int
        Parent index of each joint, -1 for the root.
    positions : (F, J, 3) float array, metres, world frame (z up)
    rotations : (F, J, 3, 3) float array
        World orientation of each joint's local frame (columns: the local axes in world).
    fps : float
        Frame rate of the file, Hz.
    unit : str
        The detected unit (a key of :data:`UNITS`).
    up_axis : str
        The file's detected up axis, such as ``"+y"``.
    """

    name: str
    dialect: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    positions: FloatArray
    rotations: FloatArray
    fps: float
    unit: str
    up_axis: str

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to one frame past the last."""
        return self.n_frames / self.fps

    def index(self, name: str) -> int:
        """Index of a joint by exact name."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"{self.name}: no joint named {name!r}") from None


def euler_matrices(angles: FloatArray, axes: str) -> FloatArray:
    """Rotation matrices ``R = R_{a0}(angles[..., 0]) R_{a1}(angles[..., 1]) ...`` (intrinsic order).

    Parameters
    ----------
    angles : (..., k) float array, radians
    axes : str of length k over ``"xyz"``
        Axis of each angle, composed left to right (BVH's channel order).

    Returns
    -------
    (..., 3, 3) float array
    """
    a = np.asarray(angles, dtype=np.float64)
    if a.shape[-1] != len(axes):
        raise ValueError(f"angles have {a.shape[-1]} components but axes {axes!r} name {len(axes)}")
    R = np.broadcast_to(np.eye(3), (*a.shape[:-1], 3, 3)).copy()
    for k, ax in enumerate(axes.lower()):
        c, s = np.cos(a[..., k]), np.sin(a[..., k])
        M = np.zeros((*a.shape[:-1], 3, 3))
        i = "xyz".index(ax)
        j, l = [(1, 2), (2, 0), (0, 1)][i]
        M[..., i, i] = 1.0
        M[..., j, j] = c
        M[..., l, l] = c
        M[..., j, l] = -s
        M[..., l, j] = s
        R = R @ M
    return R


def skeleton_span(positions: FloatArray, parents: tuple[int, ...]) -> float:
    """Median over frames of the diagonal of the joints' bounding box (file units), root joints left out.

    A person's span is about their stature whatever the pose; root joints are left out because some
    files keep a root at the origin while the body walks away from it.
    """
    keep = [j for j, p in enumerate(parents) if p >= 0] or list(range(len(parents)))
    P = positions[:, keep]
    return float(np.median(np.linalg.norm(P.max(axis=1) - P.min(axis=1), axis=1)))


def drop_rest_frame(
    positions: FloatArray, rotations: FloatArray, parents: tuple[int, ...]
) -> tuple[FloatArray, FloatArray]:
    """Drop a leading rest-pose frame (CMU's BVH files start with a T-pose that the motion jumps out of).

    The first frame goes when the largest joint jump from it to the second frame, relative to the
    skeleton's span, is over 5 % and over ten times the median of the jumps between later frames.
    """
    if positions.shape[0] < 3:
        return positions, rotations
    span = max(skeleton_span(positions, parents), 1e-12)
    keep = [j for j, p in enumerate(parents) if p >= 0] or list(range(len(parents)))
    # jumps relative to the root, so that a walking skeleton does not look like a jumping one
    rel = positions[:, keep] - positions[:, :1]
    steps = np.linalg.norm(np.diff(rel, axis=0), axis=2).max(axis=1) / span
    if steps[0] > 0.05 and steps[0] > 10 * np.median(steps[1:]):
        return positions[1:], rotations[1:]
    return positions, rotations


def detect_unit(span: float) -> str:
    """The unit of :data:`UNITS` for which a skeleton span (file units) is closest to a person's stature."""
    if not np.isfinite(span) or span <= 0:
        raise ValueError(f"cannot detect the length unit of a skeleton with span {span!r}")
    return min(UNITS, key=lambda u: abs(np.log(span * UNITS[u] / _TYPICAL_STATURE)))


def axis_change(up: str) -> FloatArray:
    """Rotation taking file coordinates with the given up axis (``"+y"``, ``"-z"`` ...) to z-up world."""
    sign = -1.0 if up[0] == "-" else 1.0
    axis = "xyz".index(up[-1])
    if axis == 2:
        return np.diag([1.0, sign, sign])
    if axis == 1:
        # (x, y, z) -> (x, -z, y): y up becomes z up, right-handed
        A = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    else:
        # x up: (x, y, z) -> (y, z, x)... keep right-handed: world z = file x
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    return A if sign > 0 else np.diag([1.0, -1.0, -1.0]) @ A


def detect_up(positions: FloatArray, joint_names: tuple[str, ...], parents: tuple[int, ...] | None = None) -> str:
    """The file axis along which the head lies above the median joint, on average over frames.

    The head is the first joint named like one; without such a name, the head found from the
    skeleton's structure (:func:`services.motion.structure.head_joint`, where ``parents`` are
    given), else the joint farthest from the root in the first frame.
    """
    names = [n.lower() for n in joint_names]
    heads = [i for i, n in enumerate(names) if "head" in n]
    top = heads[0] if heads else None
    if top is None and parents is not None:
        top = head_joint(joint_names, parents, positions)
    if top is None:
        top = int(np.argmax(np.linalg.norm(positions[0] - positions[0, 0], axis=1)))
    # the median joint stays near the pelvis, even where a file's root joint stays behind at the origin
    v = (positions[:, top] - np.median(positions, axis=1)).mean(axis=0)
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] >= 0 else "-") + "xyz"[k]


def to_world(
    name: str,
    dialect: str,
    joint_names: tuple[str, ...],
    parents: tuple[int, ...],
    offsets: FloatArray,
    positions: FloatArray,
    rotations: FloatArray,
    fps: float,
    unit_scale: float | None = None,
) -> MocapClip:
    """Convert file-unit, file-axis forward kinematics to a :class:`MocapClip`.

    Parameters
    ----------
    offsets : (J, 3) float array
        Bone vectors in file units.
    positions : (F, J, 3) float array, file units and axes
    rotations : (F, J, 3, 3) float array, file axes
    unit_scale : float, optional
        Metres per file unit when the file states it (ASF ``:units length``); detected otherwise.
    """
    if positions.ndim != 3 or positions.shape[0] == 0:
        raise ValueError(f"{name}: the clip has no frames")
    if not np.all(np.isfinite(positions)):
        raise ValueError(f"{name}: the clip has non-finite joint positions")
    if unit_scale is None:
        unit = detect_unit(skeleton_span(positions, parents))
        scale = UNITS[unit]
    else:
        scale = unit_scale
        unit = next((u for u, s in UNITS.items() if abs(s - scale) < 1e-9 * max(1.0, s)), f"{scale:g} m")
    positions, rotations = drop_rest_frame(positions, rotations, parents)
    up = detect_up(positions, joint_names, parents)
    if abs(fps - round(fps)) < 1e-3 * fps:
        fps = float(round(fps))
    A = axis_change(up)
    pos = np.einsum("ij,fkj->fki", A, positions) * scale
    rot = np.einsum("ij,fkjl->fkil", A, rotations)
    return MocapClip(
        name=name,
        dialect=dialect,
        joint_names=tuple(joint_names),
        parents=tuple(parents),
        positions=pos,
        rotations=rot,
        fps=float(fps),
        unit=unit,
        up_axis=up,
    )
