"""The 13-DOF upper-body model of Hofmann & Gavrila (CVPR 2009, section 3.2).

Pose vector
-----------
A pose is a float array of 13 joint angles in radians, in the order of the paper's Eq. 1
(:data:`POSE_NAMES`), plus a root: the torso centre in world coordinates (metres). Angles are
Euler angles of the following rotations, composed from the parent outwards:

* torso ``R = Rz(phi) Ry(theta) Rx(psi)`` about the root: ``phi`` turns about the vertical body
  axis (full 360 degrees; at 0 the person faces world +x, their left is +y), ``theta`` bends
  forwards, ``psi`` bends sideways (positive to the right).
* shoulder ``R = Rx(+-phi) Ry(-theta) Rz(+-psi)`` in the torso frame (upper sign left arm, lower
  sign right arm, so that both arms move mirror-symmetrically): ``phi`` abducts (raises the arm
  sideways; 180 degrees is straight up), ``theta`` flexes (raises the arm forwards; negative is
  backwards), ``psi`` twists the upper arm about its own axis. The upper-arm direction in the
  torso frame is ``(sin theta, +-sin phi cos theta, -cos phi cos theta)``.
* elbow ``R = Ry(-theta)``: flexion; 0 is a straight arm, positive brings the forearm forwards
  when the upper arm hangs with zero twist.
* head ``R = Rz(phi) Ry(psi)`` at the base of the neck: ``phi`` turns the head (positive to the
  left), ``psi`` nods (positive forwards).

The 8 locations of Eq. 8 (:data:`JOINT_NAMES`) are the torso centre, head centre, and the
shoulder, elbow and wrist of each arm: the same order as ``groundtruth.json``.

Parts are tapered superquadrics (:mod:`services.body.superquadric`) fixed to the segments.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.body.superquadric import Superquadric, inside_outside, mesh_faces, surface_points

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

POSE_NAMES: tuple[str, ...] = (
    "torso_phi",
    "torso_theta",
    "torso_psi",
    "l_shoulder_phi",
    "l_shoulder_theta",
    "l_shoulder_psi",
    "l_elbow_theta",
    "r_shoulder_phi",
    "r_shoulder_theta",
    "r_shoulder_psi",
    "r_elbow_theta",
    "head_phi",
    "head_psi",
)
N_DOF = len(POSE_NAMES)
POSE_INDEX = {name: i for i, name in enumerate(POSE_NAMES)}

JOINT_NAMES: tuple[str, ...] = (
    "torso",
    "head",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
)

SEGMENT_NAMES: tuple[str, ...] = ("torso", "head", "l_upper_arm", "l_lower_arm", "r_upper_arm", "r_lower_arm")

PART_NAMES: tuple[str, ...] = (
    "torso",
    "neck",
    "head",
    "l_upper_arm",
    "l_lower_arm",
    "l_hand",
    "r_upper_arm",
    "r_lower_arm",
    "r_hand",
)
"""Body parts; label masks use ``index + 1`` (0 is background)."""

PART_GROUPS: dict[str, tuple[str, ...]] = {
    "torso_head": ("torso", "neck", "head"),
    "left_arm": ("l_upper_arm", "l_lower_arm", "l_hand"),
    "right_arm": ("r_upper_arm", "r_lower_arm", "r_hand"),
}
"""The three groups for per-part shape likelihoods (section 3.7)."""

_D = np.pi / 180.0

DEFAULT_LIMITS: FloatArray = (
    np.array(
        [
            [-180.0, 180.0],  # torso_phi (wraps)
            [-15.0, 45.0],  # torso_theta
            [-25.0, 25.0],  # torso_psi
            [-40.0, 180.0],  # l_shoulder_phi
            [-60.0, 90.0],  # l_shoulder_theta
            [-90.0, 90.0],  # l_shoulder_psi
            [0.0, 150.0],  # l_elbow_theta
            [-40.0, 180.0],  # r_shoulder_phi
            [-60.0, 90.0],  # r_shoulder_theta
            [-90.0, 90.0],  # r_shoulder_psi
            [0.0, 150.0],  # r_elbow_theta
            [-70.0, 70.0],  # head_phi
            [-30.0, 40.0],  # head_psi
        ]
    )
    * _D
)
DEFAULT_LIMITS.setflags(write=False)


@dataclass(frozen=True)
class Part:
    """A superquadric fixed to a segment: its frame is the segment's, translated by ``offset`` (metres)."""

    name: str
    segment: int
    shape: Superquadric
    offset: tuple[float, float, float]


@dataclass(frozen=True)
class BodyModel:
    """Dimensions of the upper-body model (metres) and its joint limits (radians).

    The defaults are a generic adult of about 1.75 m. :meth:`scaled` gives a uniformly larger
    or smaller person.
    """

    shoulder_offset: tuple[float, float] = (0.19, 0.21)
    """Lateral (y) and vertical (z) position of each shoulder joint from the torso centre."""
    neck_base: float = 0.25
    """Height of the base of the neck (the head joint) above the torso centre."""
    head_center: float = 0.17
    """Height of the head centre above the neck base, along the head segment's z axis."""
    upper_arm_length: float = 0.29
    lower_arm_length: float = 0.26
    torso: Superquadric = Superquadric(0.11, 0.165, 0.27, e1=0.6, e2=0.9, tx=0.1, ty=0.15)
    neck: Superquadric = Superquadric(0.05, 0.055, 0.06, e1=0.4, e2=1.0)
    head: Superquadric = Superquadric(0.1, 0.08, 0.115, e1=1.0, e2=1.0, tx=0.05)
    upper_arm: Superquadric = Superquadric(0.05, 0.05, 0.165, e1=0.7, e2=1.0, tx=0.2, ty=0.2)
    lower_arm: Superquadric = Superquadric(0.04, 0.04, 0.145, e1=0.7, e2=1.0, tx=0.25, ty=0.25)
    hand: Superquadric = Superquadric(0.045, 0.02, 0.085, e1=0.8, e2=1.0)
    limits: FloatArray = field(default_factory=lambda: DEFAULT_LIMITS.copy())

    def __post_init__(self) -> None:
        lim = np.array(self.limits, dtype=np.float64)
        if lim.shape != (N_DOF, 2) or not np.all(lim[:, 0] <= lim[:, 1]):
            raise ValueError(f"limits must be a ({N_DOF}, 2) array of [low, high] radians with low <= high")
        lim.setflags(write=False)
        object.__setattr__(self, "limits", lim)
        for name in ("neck_base", "head_center", "upper_arm_length", "lower_arm_length"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be a positive length in metres")

    @property
    def parts(self) -> tuple[Part, ...]:
        """The 9 parts in :data:`PART_NAMES` order."""
        ua, la = self.upper_arm_length, self.lower_arm_length
        return (
            Part("torso", 0, self.torso, (0.0, 0.0, 0.0)),
            Part("neck", 1, self.neck, (0.0, 0.0, 0.03)),
            Part("head", 1, self.head, (0.015, 0.0, self.head_center - 0.01)),
            Part("l_upper_arm", 2, self.upper_arm, (0.0, 0.0, -ua / 2)),
            Part("l_lower_arm", 3, self.lower_arm, (0.0, 0.0, -la / 2)),
            Part("l_hand", 3, self.hand, (0.0, 0.0, -la - self.hand.a3 + 0.01)),
            Part("r_upper_arm", 4, self.upper_arm, (0.0, 0.0, -ua / 2)),
            Part("r_lower_arm", 5, self.lower_arm, (0.0, 0.0, -la / 2)),
            Part("r_hand", 5, self.hand, (0.0, 0.0, -la - self.hand.a3 + 0.01)),
        )

    def scaled(self, s: float) -> BodyModel:
        """A uniformly scaled copy (same limits)."""
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"scale must be positive, got {s!r}")
        return replace(
            self,
            shoulder_offset=(self.shoulder_offset[0] * s, self.shoulder_offset[1] * s),
            neck_base=self.neck_base * s,
            head_center=self.head_center * s,
            upper_arm_length=self.upper_arm_length * s,
            lower_arm_length=self.lower_arm_length * s,
            torso=self.torso.scaled(s),
            neck=self.neck.scaled(s),
            head=self.head.scaled(s),
            upper_arm=self.upper_arm.scaled(s),
            lower_arm=self.lower_arm.scaled(s),
            hand=self.hand.scaled(s),
        )


DEFAULT_BODY = BodyModel()


# -- rotations ------------------------------------------------------------------------------------
def _rot(axis: int, angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((*angle.shape, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rot_x(a: ArrayLike) -> FloatArray:
    """Rotations about x, ``(..., 3, 3)`` for angles ``(...)`` in radians."""
    return _rot(0, np.asarray(a, dtype=np.float64))


def rot_y(a: ArrayLike) -> FloatArray:
    """Rotations about y, ``(..., 3, 3)``."""
    return _rot(1, np.asarray(a, dtype=np.float64))


def rot_z(a: ArrayLike) -> FloatArray:
    """Rotations about z, ``(..., 3, 3)``."""
    return _rot(2, np.asarray(a, dtype=np.float64))


# -- validation -------------------------------------------------------------------------------------
def as_poses(poses: ArrayLike, roots: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """Validate poses ``(N, 13)`` (or one ``(13,)``) and roots ``(N, 3)`` (default: the origin)."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim == 1:
        P = P[None]
    if P.ndim != 2 or P.shape[1] != N_DOF:
        raise ValueError(
            f"poses must have shape (N, {N_DOF}) (radians, order {POSE_NAMES[0]}..{POSE_NAMES[-1]}), got {P.shape}"
        )
    if roots is None:
        X = np.zeros((P.shape[0], 3))
    else:
        X = np.asarray(roots, dtype=np.float64)
        if X.ndim == 1:
            X = np.broadcast_to(X, (P.shape[0], 3))
        if X.shape != (P.shape[0], 3):
            raise ValueError(f"roots must have shape ({P.shape[0]}, 3) metres, got {X.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(X))):
        raise ValueError("poses and roots must be finite")
    return P, X


def wrap_angle(a: ArrayLike) -> FloatArray:
    """Angles wrapped to [-pi, pi)."""
    out: FloatArray = (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi
    return out


# -- kinematics -------------------------------------------------------------------------------------
def segment_transforms(poses: ArrayLike, roots: ArrayLike | None = None, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """World transforms of the 6 segments (:data:`SEGMENT_NAMES`).

    Parameters
    ----------
    poses : (N, 13) float array, radians
    roots : (N, 3) float array, metres, world frame; default the origin

    Returns
    -------
    (N, 6, 4, 4) float array
        Homogeneous segment-to-world transforms.
    """
    P, X = as_poses(poses, roots)
    n = P.shape[0]
    T = np.zeros((n, 6, 4, 4))
    T[:, :, 3, 3] = 1.0
    Rt = rot_z(P[:, 0]) @ rot_y(P[:, 1]) @ rot_x(P[:, 2])
    T[:, 0, :3, :3] = Rt
    T[:, 0, :3, 3] = X

    T[:, 1, :3, :3] = Rt @ rot_z(P[:, 11]) @ rot_y(P[:, 12])
    T[:, 1, :3, 3] = X + Rt @ np.array([0.0, 0.0, body.neck_base])

    sy, sz = body.shoulder_offset
    for upper, lower, first, side in ((2, 3, 3, 1.0), (4, 5, 7, -1.0)):
        Ru = Rt @ rot_x(side * P[:, first]) @ rot_y(-P[:, first + 1]) @ rot_z(side * P[:, first + 2])
        ou = X + Rt @ np.array([0.0, side * sy, sz])
        Rl = Ru @ rot_y(-P[:, first + 3])
        ol = ou + Ru @ np.array([0.0, 0.0, -body.upper_arm_length])
        T[:, upper, :3, :3] = Ru
        T[:, upper, :3, 3] = ou
        T[:, lower, :3, :3] = Rl
        T[:, lower, :3, 3] = ol
    return T


def joints_from_transforms(T: FloatArray, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """The 8 locations ``(N, 8, 3)`` of Eq. 8 from segment transforms ``(N, 6, 4, 4)``."""
    head = T[:, 1, :3, 3] + T[:, 1, :3, 2] * body.head_center
    lw = T[:, 3, :3, 3] - T[:, 3, :3, 2] * body.lower_arm_length
    rw = T[:, 5, :3, 3] - T[:, 5, :3, 2] * body.lower_arm_length
    return np.stack(
        [T[:, 0, :3, 3], head, T[:, 2, :3, 3], T[:, 3, :3, 3], lw, T[:, 4, :3, 3], T[:, 5, :3, 3], rw], axis=1
    )


def forward_kinematics(poses: ArrayLike, roots: ArrayLike | None = None, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """The 8 locations of Eq. 8 (:data:`JOINT_NAMES`) for each pose.

    Parameters
    ----------
    poses : (N, 13) or (13,) float array, radians
    roots : (N, 3) or (3,) float array, metres, world frame; default the origin

    Returns
    -------
    (N, 8, 3) float array, metres, world frame
    """
    return joints_from_transforms(segment_transforms(poses, roots, body), body)


def joint_distance(joints_a: ArrayLike, joints_b: ArrayLike) -> FloatArray:
    """``d_x`` of Eq. 8 on joint locations: the mean Euclidean distance over the 8 locations.

    Parameters
    ----------
    joints_a, joints_b : (..., 8, 3) float arrays, metres (broadcast against each other)

    Returns
    -------
    (...) float array, metres
    """
    a = np.asarray(joints_a, dtype=np.float64)
    b = np.asarray(joints_b, dtype=np.float64)
    if a.shape[-2:] != (len(JOINT_NAMES), 3) or b.shape[-2:] != (len(JOINT_NAMES), 3):
        raise ValueError(f"joint arrays must end in shape (8, 3), got {a.shape} and {b.shape}")
    out: FloatArray = np.linalg.norm(a - b, axis=-1).mean(axis=-1)
    return out


def pose_distance(
    poses_a: ArrayLike,
    roots_a: ArrayLike | None,
    poses_b: ArrayLike,
    roots_b: ArrayLike | None,
    body: BodyModel = DEFAULT_BODY,
) -> FloatArray:
    """``d_x`` of Eq. 8 between poses (with roots): ``(N,)`` metres for ``N`` pairs."""
    return joint_distance(forward_kinematics(poses_a, roots_a, body), forward_kinematics(poses_b, roots_b, body))


# -- plausibility -----------------------------------------------------------------------------------
def within_limits(poses: ArrayLike, body: BodyModel = DEFAULT_BODY) -> BoolArray:
    """``(N,)`` bool: every angle within the body's limits (the torso turn wraps and is always valid)."""
    P, _ = as_poses(poses)
    lim = body.limits
    ok = (lim[:, 0] - 1e-9 <= P) & (lim[:, 1] + 1e-9 >= P)
    ok[:, 0] = True
    out: BoolArray = np.all(ok, axis=1)
    return out


def upper_arm_directions(poses: ArrayLike) -> FloatArray:
    """Unit upper-arm directions in the torso frame, ``(N, 2, 3)`` for (left, right) arms.

    The lateral component is mirrored for the right arm, so ``[..., 1] > 0`` means "away from the
    body's midline" for both arms.
    """
    P, _ = as_poses(poses)
    out = np.zeros((P.shape[0], 2, 3))
    for k, first in enumerate((3, 7)):
        phi, theta = P[:, first], P[:, first + 1]
        out[:, k] = np.stack([np.sin(theta), np.sin(phi) * np.cos(theta), -np.cos(phi) * np.cos(theta)], axis=1)
    return out


def anatomically_plausible(poses: ArrayLike, body: BodyModel = DEFAULT_BODY) -> BoolArray:
    """Rule-based anatomical plausibility (before collision detection).

    Rules, each applied to both arms:

    1. every angle within the joint limits;
    2. an upper arm may cross the body's midline only in front of the body: lateral component
       below -0.2 needs a forward component of at least 0.3;
    3. an arm raised above the horizontal may not point backwards by more than 30 degrees:
       upward component above 0.2 needs a forward component of at least -0.5.

    Returns
    -------
    (N,) bool array
    """
    ok = within_limits(poses, body)
    d = upper_arm_directions(poses)
    fwd, lat, up = d[..., 0], d[..., 1], d[..., 2]
    ok &= ~np.any((lat < -0.2) & (fwd < 0.3), axis=1)
    ok &= ~np.any((up > 0.2) & (fwd < -0.5), axis=1)
    return ok


_ADJACENT = {
    ("torso", "neck"),
    ("neck", "head"),
    ("torso", "l_upper_arm"),
    ("torso", "r_upper_arm"),
    ("l_upper_arm", "l_lower_arm"),
    ("l_lower_arm", "l_hand"),
    ("r_upper_arm", "r_lower_arm"),
    ("r_lower_arm", "r_hand"),
    ("neck", "l_upper_arm"),
    ("neck", "r_upper_arm"),
}
COLLISION_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, j)
    for i in range(len(PART_NAMES))
    for j in range(i + 1, len(PART_NAMES))
    if (PART_NAMES[i], PART_NAMES[j]) not in _ADJACENT and (PART_NAMES[j], PART_NAMES[i]) not in _ADJACENT
)
"""Part pairs checked for self-collision: all but those joined at a joint."""


def part_transforms(poses: ArrayLike, roots: ArrayLike | None = None, body: BodyModel = DEFAULT_BODY) -> FloatArray:
    """Part-to-world transforms ``(N, 9, 4, 4)`` (:data:`PART_NAMES` order)."""
    T = segment_transforms(poses, roots, body)
    parts = body.parts
    out = T[:, [p.segment for p in parts]].copy()
    offsets = np.array([p.offset for p in parts])
    out[:, :, :3, 3] += np.einsum("npij,pj->npi", out[:, :, :3, :3], offsets)
    return out


def self_collisions(
    poses: ArrayLike, body: BodyModel = DEFAULT_BODY, tolerance: float = 0.9, samples: tuple[int, int] = (9, 12)
) -> BoolArray:
    """``(N,)`` bool: whether any two non-adjacent parts interpenetrate.

    Surface samples of each part of a pair are mapped into the other part's frame and tested
    with the superquadric inside-outside function; a sample with ``F < tolerance`` counts as a
    collision (``tolerance < 1`` forgives grazing contact, such as an arm resting on the torso).
    Pairs whose bounding spheres are apart are skipped.

    Parameters
    ----------
    poses : (N, 13) float array, radians
    tolerance : float
        Inside-outside threshold in (0, 1].
    samples : (n_eta, n_omega)
        Surface sampling of each part.
    """
    if not 0 < tolerance <= 1:
        raise ValueError(f"tolerance must lie in (0, 1], got {tolerance!r}")
    P, _ = as_poses(poses)
    T = part_transforms(P, None, body)
    parts = body.parts
    local = [surface_points(p.shape, *samples) for p in parts]
    radii = np.array([p.shape.bounding_radius for p in parts])
    hit = np.zeros(P.shape[0], dtype=bool)
    centers = T[:, :, :3, 3]
    for i, j in COLLISION_PAIRS:
        near = np.linalg.norm(centers[:, i] - centers[:, j], axis=1) < radii[i] + radii[j]
        near &= ~hit
        if not near.any():
            continue
        idx = np.flatnonzero(near)
        Tn = T[idx]
        collide = np.zeros(len(idx), dtype=bool)
        for src, dst in ((i, j), (j, i)):
            Ts, Td = Tn[:, src], Tn[:, dst]
            world = np.einsum("nab,pb->npa", Ts[:, :3, :3], local[src]) + Ts[:, None, :3, 3]
            rel = np.einsum("nba,npb->npa", Td[:, :3, :3], world - Td[:, None, :3, 3])
            collide |= (inside_outside(parts[dst].shape, rel) < tolerance).any(axis=1)
        hit[idx[collide]] = True
    return hit


# -- meshes ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BodyMesh:
    """Triangle mesh of all parts in their own frames, ready to be posed.

    Attributes
    ----------
    local : (V, 3) float array, metres
        Vertices in their part's frame.
    part : (V,) int array
        Part index (:data:`PART_NAMES`) of each vertex.
    faces : (F, 3) int array
        Triangles over all vertices.
    face_part : (F,) int array
        Part index of each triangle.
    """

    local: FloatArray
    part: NDArray[np.int32]
    faces: NDArray[np.int32]
    face_part: NDArray[np.int32]


def body_mesh(body: BodyModel = DEFAULT_BODY, n_eta: int = 10, n_omega: int = 14) -> BodyMesh:
    """The body's triangle mesh with ``n_eta`` latitudes and ``n_omega`` longitudes per part."""
    verts, part, faces, face_part = [], [], [], []
    base = 0
    f = mesh_faces(n_eta, n_omega)
    for k, p in enumerate(body.parts):
        v = surface_points(p.shape, n_eta, n_omega)
        verts.append(v)
        part.append(np.full(len(v), k, dtype=np.int32))
        faces.append(f + base)
        face_part.append(np.full(len(f), k, dtype=np.int32))
        base += len(v)
    return BodyMesh(
        local=np.concatenate(verts),
        part=np.concatenate(part),
        faces=np.concatenate(faces).astype(np.int32),
        face_part=np.concatenate(face_part),
    )


def posed_vertices(
    mesh: BodyMesh, poses: ArrayLike, roots: ArrayLike | None = None, body: BodyModel = DEFAULT_BODY
) -> FloatArray:
    """World positions ``(N, V, 3)`` of the mesh's vertices for each pose."""
    T = part_transforms(poses, roots, body)[:, mesh.part]
    out: FloatArray = np.einsum("nvab,vb->nva", T[:, :, :3, :3], mesh.local) + T[:, :, :3, 3]
    return out
