"""Rendered people: a smooth skinned full-body mesh with clothing, unlike the estimation model.

The estimator matches the superquadric model of :mod:`services.body.model`; rendering that same
model would be the inverse crime. An actor here is a different and more detailed body: smooth
swept surfaces (superelliptic cross-sections with anatomical profiles) for torso, neck, head
(with nose, ears and hair), arms, hands, legs and shoes, skinned to a 15-bone skeleton by linear
blend skinning with smooth weights across the joints. Clothing is offset surfaces: a shirt or a
loose jacket whose hem flares below the hips, long or short sleeves with wider cuffs, trousers
over the legs. Proportions (stature, shoulder width, limb lengths, girths) are drawn about +-10 %
per actor, and clothing textures are plain, striped, checked or dotted, sometimes with the arms
in the torso's colour (the hard case the paper names).

Posing (:func:`pose_actor`) takes a :class:`~services.motion.track.BodyMotion` and drives the upper
body one of two ways (:data:`SKELETONS`):

* ``"model"``: the 13-DOF angles drive the upper body exactly (through
  :func:`services.body.model.segment_transforms` with the actor's own dimensions,
  :meth:`ActorShape.body_model`): a rigid torso, shoulders fixed to it. The 8 joints of
  ``groundtruth.json`` are the actor's own torso centre, head centre and shoulder, elbow and wrist
  joint centres, and the angles with the root reproduce them exactly through
  ``forward_kinematics(angles, root, body=shape.body_model())``.
* ``"capture"`` (motion capture only): the captured skeleton drives it
  (:class:`~services.motion.track.UpperBody`), at the actor's size: the abdomen and chest bend as
  the captured spine does, the clavicles turn (shrug) as captured, the arms point as captured,
  the head turns and nods with the captured head, nothing clamped to the model's limits. The actor's
  bones (see :func:`capture_joints`) are the capture's joints with the actor's lengths, and the 8
  ground-truth joints are those joints. The 13-DOF angles are then only the model's closest pose
  (:func:`services.body.fit.fit_pose`), with its error per frame.

Either way the motion's pelvis and leg directions drive the legs, scaled to the actor's leg
length, and the feet are put on the floor. The mesh has two sets of skinning weights: the rigid
torso's (``bones``, ``weights``) and the articulated one's (``capture_bones``,
``capture_weights``), where the torso's share of each vertex is split between abdomen, chest and
clavicle, so that the garment bends at the waist and the shoulders lift with the clavicles.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.body.model import DEFAULT_BODY, BodyModel, joints_from_transforms, rot_y, segment_transforms, wrap_angle
from services.motion.track import BodyMotion, UpperBody

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int32]

BONES: tuple[str, ...] = (
    "pelvis",
    "torso",
    "head",
    "l_upper_arm",
    "l_forearm",
    "l_hand",
    "r_upper_arm",
    "r_forearm",
    "r_hand",
    "l_thigh",
    "l_shin",
    "l_foot",
    "r_thigh",
    "r_shin",
    "r_foot",
    "spine",
    "l_clavicle",
    "r_clavicle",
)
"""Bones of the actor's skeleton. ``torso`` is the chest; ``spine`` (the abdomen) and the clavicles
move apart from it only with a captured skeleton (with the model's they move with the chest)."""
_B = {name: i for i, name in enumerate(BONES)}
SKELETONS = ("model", "capture")
_CAPTURE_SLOTS = 4
_TILE = 256
_ATLAS = 4 * _TILE
_TILES = {"top": 0, "sleeve": 1, "trousers": 2, "skin": 3, "hair": 4, "shoes": 5, "face": 6}

PATTERNS = ("plain", "hstripes", "vstripes", "checks", "dots")


# -- shape and outfit -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActorShape:
    """Body dimensions of an actor, metres (a 1.75 m adult at ``scale`` 1)."""

    scale: float = 1.0
    shoulder_half_width: float = 0.19
    shoulder_height: float = 0.21
    neck_base: float = 0.25
    head_center: float = 0.17
    upper_arm: float = 0.29
    lower_arm: float = 0.26
    hand: float = 0.18
    pelvis_drop: float = 0.26
    hip_half_width: float = 0.09
    thigh: float = 0.44
    shin: float = 0.43
    ankle_height: float = 0.08
    foot: float = 0.25
    torso_girth: float = 1.0
    limb_girth: float = 1.0
    head_size: float = 1.0

    def body_model(self) -> BodyModel:
        """The 13-DOF model with this actor's joint layout (superquadrics of the default body, scaled).

        ``forward_kinematics(angles, root, body=shape.body_model())`` gives the actor's true joints.
        """
        base = DEFAULT_BODY.scaled(self.scale)
        return replace(
            base,
            shoulder_offset=(self.shoulder_half_width, self.shoulder_height),
            neck_base=self.neck_base,
            head_center=self.head_center,
            upper_arm_length=self.upper_arm,
            lower_arm_length=self.lower_arm,
        )

    @property
    def leg_length(self) -> float:
        """Hip-to-ankle length, metres."""
        return self.thigh + self.shin

    @property
    def stature(self) -> float:
        """Standing height, metres (floor to the top of the head)."""
        return (
            self.ankle_height
            + self.leg_length
            + self.pelvis_drop
            + self.neck_base
            + self.head_center
            + 0.115 * self.scale * self.head_size
        )

    def to_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


def random_shape(rng: np.random.Generator, spread: float = 0.1) -> ActorShape:
    """Proportions drawn about the default: stature and each length and girth within +-``spread``."""

    def u(width: float = spread) -> float:
        return float(rng.uniform(1.0 - width, 1.0 + width))

    s = u()
    d = ActorShape()
    torso = u(spread / 2)
    return ActorShape(
        scale=s,
        shoulder_half_width=d.shoulder_half_width * s * u(),
        shoulder_height=d.shoulder_height * s * torso,
        neck_base=d.neck_base * s * torso,
        head_center=d.head_center * s * u(spread / 2),
        upper_arm=d.upper_arm * s * u(),
        lower_arm=d.lower_arm * s * u(),
        hand=d.hand * s * u(spread / 2),
        pelvis_drop=d.pelvis_drop * s * torso,
        hip_half_width=d.hip_half_width * s * u(),
        thigh=d.thigh * s * u(),
        shin=d.shin * s * u(),
        ankle_height=d.ankle_height * s,
        foot=d.foot * s * u(spread / 2),
        torso_girth=u(),
        limb_girth=u(),
        head_size=u(spread / 2),
    )


@dataclass(frozen=True)
class Fabric:
    """A clothing texture: pattern name, two colours (RGB 0..255) and a period in metres."""

    pattern: str
    color: tuple[int, int, int]
    color2: tuple[int, int, int]
    period: float = 0.05

    def to_dict(self) -> dict[str, object]:
        return {"pattern": self.pattern, "color": list(self.color), "color2": list(self.color2), "period": self.period}


@dataclass(frozen=True)
class Outfit:
    """What an actor wears and looks like."""

    top: str
    """``"jacket"`` (loose, long hem) or ``"shirt"`` (close-fitting)."""
    sleeves: str
    """``"long"`` or ``"short"``."""
    top_fabric: Fabric
    sleeve_fabric: Fabric
    trousers: Fabric
    skin: tuple[int, int, int]
    hair: tuple[int, int, int]
    hair_style: str
    """``"short"``, ``"long"`` or ``"none"``."""
    shoes: tuple[int, int, int]

    @property
    def arms_match_torso(self) -> bool:
        return self.sleeves == "long" and self.sleeve_fabric == self.top_fabric

    def to_dict(self) -> dict[str, object]:
        return {
            "top": self.top,
            "sleeves": self.sleeves,
            "top_fabric": self.top_fabric.to_dict(),
            "sleeve_fabric": self.sleeve_fabric.to_dict(),
            "trousers": self.trousers.to_dict(),
            "skin": list(self.skin),
            "hair": list(self.hair),
            "hair_style": self.hair_style,
            "shoes": list(self.shoes),
            "arms_match_torso": self.arms_match_torso,
        }


_CLOTH_COLOURS = (
    (30, 36, 60),
    (20, 20, 22),
    (90, 90, 95),
    (150, 150, 150),
    (225, 225, 220),
    (120, 30, 35),
    (190, 40, 40),
    (40, 90, 50),
    (60, 110, 170),
    (200, 170, 60),
    (110, 80, 55),
    (170, 120, 90),
    (90, 50, 110),
    (230, 120, 40),
    (70, 140, 140),
)
_SKIN = ((255, 220, 190), (235, 190, 155), (200, 150, 115), (160, 110, 80), (110, 75, 55), (80, 55, 40))
_HAIR = ((25, 20, 18), (60, 40, 25), (110, 75, 40), (190, 150, 90), (150, 150, 150), (120, 50, 30))


def _colour(rng: np.random.Generator, palette: tuple[tuple[int, int, int], ...]) -> tuple[int, int, int]:
    base = np.asarray(palette[int(rng.integers(len(palette)))], dtype=np.float64)
    c = np.clip(base * rng.uniform(0.85, 1.15) + rng.normal(0, 6, 3), 0, 255)
    return (int(c[0]), int(c[1]), int(c[2]))


def random_fabric(rng: np.random.Generator) -> Fabric:
    pattern = str(rng.choice(PATTERNS, p=[0.4, 0.2, 0.1, 0.15, 0.15]))
    c1 = _colour(rng, _CLOTH_COLOURS)
    c2 = _colour(rng, _CLOTH_COLOURS)
    return Fabric(pattern, c1, c2, float(rng.uniform(0.03, 0.09)))


def random_outfit(rng: np.random.Generator) -> Outfit:
    """Clothing and colours; in about half the outfits the sleeves are of the torso's fabric."""
    top_fabric = random_fabric(rng)
    sleeves = "long" if rng.random() < 0.75 else "short"
    sleeve_fabric = top_fabric if rng.random() < 0.55 else random_fabric(rng)
    trousers = Fabric(
        "plain" if rng.random() < 0.8 else "checks",
        _colour(rng, _CLOTH_COLOURS[:5] + _CLOTH_COLOURS[10:12]),
        _colour(rng, _CLOTH_COLOURS),
        0.06,
    )
    return Outfit(
        top="jacket" if rng.random() < 0.5 else "shirt",
        sleeves=sleeves,
        top_fabric=top_fabric,
        sleeve_fabric=sleeve_fabric,
        trousers=trousers,
        skin=_colour(rng, _SKIN),
        hair=_colour(rng, _HAIR),
        hair_style=str(rng.choice(["short", "long", "none"], p=[0.6, 0.3, 0.1])),
        shoes=_colour(rng, _CLOTH_COLOURS[:4] + _CLOTH_COLOURS[10:11]),
    )


# -- textures ---------------------------------------------------------------------------------------
def fabric_tile(fabric: Fabric, around: float, along: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """A ``256 x 256`` RGB tile of ``fabric`` for a surface ``around`` metres round and ``along`` long.

    Rows run along the surface, columns around it.
    """
    n = _TILE
    v, u = np.mgrid[0:n, 0:n].astype(np.float64)
    x = u / n * around
    y = v / n * along
    p = fabric.period
    if fabric.pattern == "hstripes":
        m = (np.floor(y / (p / 2)) % 2).astype(bool)
    elif fabric.pattern == "vstripes":
        m = (np.floor(x / (p / 2)) % 2).astype(bool)
    elif fabric.pattern == "checks":
        m = ((np.floor(x / p) + np.floor(y / p)) % 2).astype(bool)
    elif fabric.pattern == "dots":
        m = ((x % p - p / 2) ** 2 + (y % p - p / 2) ** 2) < (p * 0.22) ** 2
    else:
        m = np.zeros((n, n), dtype=bool)
    img = np.where(m[..., None], np.array(fabric.color2, dtype=np.float64), np.array(fabric.color, dtype=np.float64))
    grain = rng.normal(0.0, 1.0, (n, n))
    grain = (grain + np.roll(grain, 1, 0) + np.roll(grain, 1, 1)) / 3.0
    img *= 1.0 + 0.05 * grain[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _plain_tile(colour: tuple[int, int, int], rng: np.random.Generator, grain: float = 0.03) -> NDArray[np.uint8]:
    img = np.ones((_TILE, _TILE, 3)) * np.array(colour, dtype=np.float64)
    img *= 1.0 + grain * rng.normal(0.0, 1.0, (_TILE, _TILE))[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _face_tile(skin: tuple[int, int, int], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Head skin with eyes, brows and mouth at the front (column 0.5 faces forward, row 0 is the top)."""
    img = _plain_tile(skin, rng, 0.02).astype(np.float64)
    n = _TILE
    v, u = np.mgrid[0:n, 0:n] / n
    dark = np.array(skin, dtype=np.float64) * 0.35
    for du in (-0.055, 0.055):
        eye = ((u - 0.5 - du) / 0.018) ** 2 + ((v - 0.47) / 0.012) ** 2 < 1
        brow = (np.abs(u - 0.5 - du) < 0.03) & (np.abs(v - 0.425) < 0.006)
        img[eye | brow] = dark
    mouth = (np.abs(u - 0.5) < 0.035) & (np.abs(v - 0.64) < 0.007)
    img[mouth] = np.array(skin, dtype=np.float64) * np.array([0.75, 0.5, 0.5])
    return np.clip(img, 0, 255).astype(np.uint8)


# -- mesh construction --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActorMesh:
    """A skinned actor mesh in its bind pose.

    Attributes
    ----------
    vertices, normals : (V, 3) float arrays, bind pose, world frame
    uv : (V, 2) float array
        Texture coordinates into ``texture`` (OpenGL convention: v = 0 at the bottom row).
    faces : (F, 3) int array
    bones : (V, 3) int array
        Up to three bones (:data:`BONES`) per vertex.
    weights : (V, 3) float array
        Skinning weights, summing to 1.
    bind_inverse : (B, 4, 4) float array
        Inverse bind transforms of the bones.
    texture : (1024, 1024, 3) uint8 array, RGB
    shoe : (V,) bool array
        Vertices of the shoes (for putting the feet on the floor).
    capture_bones, capture_weights : (V, 4) int and float arrays
        The skinning for a captured skeleton: the torso's share split between abdomen, chest and
        clavicles (the same as ``bones``/``weights`` where the torso has no share).
    """

    vertices: FloatArray
    normals: FloatArray
    uv: FloatArray
    faces: IntArray
    bones: IntArray
    weights: FloatArray
    bind_inverse: FloatArray
    texture: NDArray[np.uint8]
    shoe: NDArray[np.bool_]
    capture_bones: IntArray
    capture_weights: FloatArray


class _Builder:
    def __init__(self) -> None:
        self.v: list[FloatArray] = []
        self.uv: list[FloatArray] = []
        self.f: list[IntArray] = []
        self.groups: list[IntArray] = []
        self.bones: list[IntArray] = []
        self.w: list[FloatArray] = []
        self.shoe: list[NDArray[np.bool_]] = []
        self.n = 0
        self.n_groups = 0

    def add(
        self,
        verts: FloatArray,
        uv: FloatArray,
        faces: IntArray,
        groups: IntArray,
        bones: IntArray,
        weights: FloatArray,
        shoe: bool = False,
    ) -> None:
        # weld coincident vertices (texture seams, poles) so that their normals are shared
        _, weld = np.unique(np.round(verts / 1e-7).astype(np.int64), axis=0, return_inverse=True)
        groups = weld.reshape(-1).astype(np.int32)
        self.v.append(verts)
        self.uv.append(uv)
        self.f.append(faces + self.n)
        self.groups.append(groups + self.n_groups)
        self.bones.append(bones)
        self.w.append(weights)
        self.shoe.append(np.full(len(verts), shoe))
        self.n += len(verts)
        self.n_groups += int(groups.max()) + 1


def _superellipse(theta: FloatArray, e: float) -> tuple[FloatArray, FloatArray]:
    c, s = np.cos(theta), np.sin(theta)
    return np.sign(c) * np.abs(c) ** (2.0 / e), np.sign(s) * np.abs(s) ** (2.0 / e)


def _tube(
    origin: FloatArray,
    axis: FloatArray,
    e1: FloatArray,
    e2: FloatArray,
    along: FloatArray,
    ra: FloatArray,
    rb: FloatArray,
    shift: FloatArray,
    n_around: int,
    tile: int,
    exponent: float = 2.0,
    close: tuple[bool, bool] = (True, True),
) -> tuple[FloatArray, FloatArray, IntArray, IntArray, FloatArray]:
    """A swept surface: rings at distances ``along`` from ``origin`` on ``axis``.

    Ring k has semi-axes ``ra[k]`` (along ``e1``) and ``rb[k]`` (along ``e2``) and is shifted by
    ``shift[k]`` along ``e1``. Column 0 of the texture tile lies on ``-e1``; closed ends get a pole.

    Returns vertices, uv, faces, weld groups and the distance along the axis of each vertex.
    """
    n_r = len(along)
    theta = np.linspace(-np.pi, np.pi, n_around + 1)
    cx, cy = _superellipse(theta, exponent)
    cx = -cx  # column 0 (theta = -pi) on -e1: the seam runs down the back for e1 = forward
    cy = -cy
    pts = (
        origin[None, None, :]
        + along[:, None, None] * axis[None, None, :]
        + (ra[:, None] * cx[None, :] + shift[:, None])[..., None] * e1[None, None, :]
        + (rb[:, None] * cy[None, :])[..., None] * e2[None, None, :]
    )
    verts = pts.reshape(-1, 3)
    tx, ty = tile % 4, tile // 4
    m = 2.0 / _ATLAS
    u = (tx + m + (1 - 2 * m) * np.linspace(0, 1, n_around + 1)) / 4.0
    span = along[-1] - along[0] if along[-1] != along[0] else 1.0
    vv = (along - along[0]) / span
    # OpenGL texture v runs bottom-up; tile rows run top-down
    v = 1.0 - (ty + m + (1 - 2 * m) * vv) / 4.0
    uv = np.stack(np.broadcast_arrays(u[None, :], v[:, None]), axis=-1).reshape(-1, 2)
    groups = (np.arange(n_r)[:, None] * n_around + (np.arange(n_around + 1) % n_around)[None, :]).reshape(-1)
    faces = []
    for k in range(n_r - 1):
        a = k * (n_around + 1) + np.arange(n_around)
        b = a + n_around + 1
        faces.append(np.stack([a, b, a + 1], axis=1))
        faces.append(np.stack([a + 1, b, b + 1], axis=1))
    dist = np.repeat(along, n_around + 1)
    extra_v: list[FloatArray] = []
    extra_uv: list[FloatArray] = []
    extra_g: list[int] = []
    extra_d: list[float] = []
    base = len(verts)
    ng = n_r * n_around
    for end, k in ((0, 0), (1, n_r - 1)):
        if not close[end]:
            continue
        centre = origin + along[k] * axis + shift[k] * e1
        ring = k * (n_around + 1) + np.arange(n_around)
        idx = base + len(extra_v)
        extra_v.append(centre)
        extra_uv.append(uv[ring].mean(axis=0))
        extra_g.append(ng + len(extra_g))
        extra_d.append(along[k])
        if end == 0:
            faces.append(np.stack([np.full(n_around, idx), ring, ring + 1], axis=1))
        else:
            faces.append(np.stack([np.full(n_around, idx), ring + 1, ring], axis=1))
    if extra_v:
        verts = np.vstack([verts, np.asarray(extra_v)])
        uv = np.vstack([uv, np.asarray(extra_uv)])
        groups = np.concatenate([groups, np.asarray(extra_g)])
        dist = np.concatenate([dist, np.asarray(extra_d)])
    F = np.concatenate(faces).astype(np.int32)
    # outward orientation: flip if the first face's normal points towards the axis
    tri = verts[F[0]]
    nrm = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    radial = tri.mean(axis=0) - (origin + np.dot(tri.mean(axis=0) - origin, axis) * axis)
    if np.dot(nrm, radial) < 0:
        F = F[:, ::-1].copy()
    return verts, uv, F, groups.astype(np.int32), dist


def _profile(points: list[tuple[float, float, float, float]], n: int) -> tuple[FloatArray, ...]:
    """Interpolate a (t, ra, rb, shift) control profile at ``n`` rings (t in metres along the axis)."""
    P = np.asarray(points, dtype=np.float64)
    t = np.linspace(P[0, 0], P[-1, 0], n)
    return t, np.interp(t, P[:, 0], P[:, 1]), np.interp(t, P[:, 0], P[:, 2]), np.interp(t, P[:, 0], P[:, 3])


def _weights_two(dist: FloatArray, a: int, b: int, at: float, width: float) -> tuple[IntArray, FloatArray]:
    """Blend from bone a to bone b around distance ``at`` over ``width`` metres (smoothstep)."""
    x = np.clip((dist - at + width / 2) / width, 0.0, 1.0)
    wb = x * x * (3 - 2 * x)
    bones = np.zeros((len(dist), 3), dtype=np.int32)
    bones[:, 0], bones[:, 1], bones[:, 2] = a, b, a
    w = np.stack([1 - wb, wb, np.zeros_like(wb)], axis=1)
    return bones, w


def bind_motion(shape: ActorShape) -> BodyMotion:
    """One frame of motion for the bind pose: upright, facing +x, arms slightly out, legs straight."""
    angles = np.zeros((1, 13))
    angles[0, 3] = angles[0, 7] = np.deg2rad(10.0)
    legs = np.zeros((1, 2, 3, 3))
    for k in range(2):
        legs[0, k, 0] = legs[0, k, 1] = np.array([0.0, 0.0, -1.0])
        legs[0, k, 2] = np.array([np.cos(0.25), 0.0, -np.sin(0.25)])
    return BodyMotion(
        name="bind",
        fps=1.0,
        angles=angles,
        pelvis=np.array([[0.0, 0.0, shape.ankle_height + shape.leg_length]]),
        pelvis_rot=np.eye(3)[None],
        legs=legs,
        wrists=np.zeros((1, 2)),
        leg_length=shape.leg_length,
        grounded="frame",
    )


def build_mesh(shape: ActorShape, outfit: Outfit, seed: int = 0, detail: str = "high") -> ActorMesh:
    """The actor's skinned mesh and texture atlas.

    Parameters
    ----------
    detail : str
        ``"high"`` for people of interest, ``"low"`` for background people (fewer triangles).
    """
    if detail not in ("high", "low"):
        raise ValueError(f"detail must be 'high' or 'low', got {detail!r}")
    rng = np.random.default_rng(seed)
    hi = detail == "high"
    na = 28 if hi else 14
    nl = 1.0 if hi else 0.5
    bind = pose_actor(shape, bind_motion(shape), ground=False)
    T = bind.transforms[0]
    s = shape.scale
    g = shape.torso_girth
    lg = shape.limb_girth
    b = _Builder()
    X, Y, Z = np.eye(3)

    def add(
        verts: FloatArray,
        uv: FloatArray,
        faces: IntArray,
        groups: IntArray,
        bw: tuple[IntArray, FloatArray],
        shoe: bool = False,
    ) -> None:
        b.add(verts, uv, faces, groups, bw[0], bw[1], shoe)

    root = T[_B["torso"], :3, 3]
    pelvis = T[_B["pelvis"], :3, 3]
    z_p = pelvis[2] - root[2]
    jacket = outfit.top == "jacket"
    off = 0.022 if jacket else 0.006

    def torso_weights(verts: FloatArray) -> tuple[IntArray, FloatArray]:
        z = verts[:, 2] - root[2]
        waist = z_p + 0.12 * s
        x = np.clip((z - waist + 0.07 * s) / (0.16 * s), 0.0, 1.0)
        wt = x * x * (3 - 2 * x)
        bones = np.zeros((len(verts), 3), dtype=np.int32)
        w = np.zeros((len(verts), 3))
        bones[:, 0], bones[:, 1] = _B["pelvis"], _B["torso"]
        w[:, 0], w[:, 1] = 1 - wt, wt
        # the shoulder caps follow the upper arms a little
        for side in ("l", "r"):
            sh = T[_B[f"{side}_upper_arm"], :3, 3]
            d = np.linalg.norm(verts - sh, axis=1)
            wa = 0.5 * np.clip(1.0 - d / (0.09 * s), 0.0, 1.0)
            sel = (wa > w[:, 2]) & (np.sign(verts[:, 1]) == (1 if side == "l" else -1))
            bones[sel, 2] = _B[f"{side}_upper_arm"]
            w[sel, 2] = wa[sel]
        w /= w.sum(axis=1, keepdims=True)
        return bones, w

    # torso garment from the hem to the neck
    hem = z_p - (0.16 if jacket else 0.06) * s
    flare = 0.035 if jacket else 0.0
    prof = [
        (hem, 0.125 * g + off + flare, 0.170 * g + off + flare, 0.0),
        (z_p + 0.06 * s, 0.115 * g + off, 0.160 * g + off, 0.0),
        (z_p + 0.14 * s, 0.105 * g + off, 0.145 * g + off, 0.005),
        (0.05 * s, 0.120 * g + off, 0.165 * g + off, 0.012),
        (0.17 * s, 0.112 * g + off, 0.180 * g + off, 0.008),
        (shape.shoulder_height + 0.025 * s, 0.085 * g + off, 0.160 * g + off, 0.0),
        (shape.neck_base - 0.005, 0.062 + off / 2, 0.075 + off / 2, 0.0),
        (shape.neck_base + 0.005, 0.056, 0.062, 0.0),
    ]
    t, ra, rb, sh = _profile(prof, int(30 * nl) + 4)
    v, uv, f, gr, _ = _tube(root, Z, X, Y, t, ra * s, rb * s, sh * s, na, _TILES["top"], 2.6, (False, True))
    add(v, uv, f, gr, torso_weights(v))
    # pelvis in trouser fabric (shows below a shirt)
    prof = [
        (z_p - 0.10 * s, 0.04, 0.05, 0.0),
        (z_p - 0.085 * s, 0.105 * g, 0.150 * g, 0.0),
        (z_p, 0.118 * g + 0.009, 0.165 * g + 0.009, 0.0),
        (z_p + 0.12 * s, 0.107 * g + 0.009, 0.148 * g + 0.009, 0.005),
    ]
    t, ra, rb, sh = _profile(prof, int(10 * nl) + 3)
    v, uv, f, gr, _ = _tube(root, Z, X, Y, t, ra * s, rb * s, sh * s, na, _TILES["trousers"], 2.6, (True, False))
    add(v, uv, f, gr, torso_weights(v))

    # neck
    neck0 = root + Z * (shape.neck_base - 0.05 * s)
    t, ra, rb, sh = _profile([(0.0, 0.052, 0.055, 0.0), (0.14 * s, 0.048, 0.05, 0.005)], int(6 * nl) + 2)
    v, uv, f, gr, dist = _tube(neck0, Z, X, Y, t, ra * s * lg, rb * s * lg, sh, na // 2 + 2, _TILES["skin"])
    add(v, uv, f, gr, _weights_two(dist, _B["torso"], _B["head"], 0.06 * s, 0.06 * s))

    # head: an egg-shaped surface of revolution about the head centre, face forward (+x)
    hc = joints_from_transforms(bind.segments[0:1], shape.body_model())[0, 1]
    hs = s * shape.head_size
    lat = np.linspace(0, np.pi, int(16 * nl) + 6)
    t = -np.cos(lat) * 0.118 * hs
    radius = np.sin(lat) ** 0.9
    ra = radius * 0.098 * hs * (1.0 + 0.04 * np.cos(lat))
    rb = radius * 0.080 * hs
    sh = 0.008 * hs * np.sin(lat)
    v, uv, f, gr, _ = _tube(hc, Z, X, Y, t, ra, rb, sh, na + 4, _TILES["face"], 2.2, (False, False))
    head_bw = (np.full((len(v), 3), _B["head"], dtype=np.int32), np.tile([1.0, 0.0, 0.0], (len(v), 1)))
    add(v, uv, f, gr, head_bw)
    # nose and ears: (centre, radii)
    for centre, radii in (
        (hc + np.array([0.098, 0.0, -0.018]) * hs, (0.022, 0.012, 0.024)),
        (hc + np.array([-0.005, 0.079, -0.005]) * hs, (0.018, 0.01, 0.028)),
        (hc + np.array([-0.005, -0.079, -0.005]) * hs, (0.018, 0.01, 0.028)),
    ):
        lat = np.linspace(0, np.pi, 7)
        t = -np.cos(lat) * radii[2] * hs
        v, uv, f, gr, _ = _tube(
            centre, Z, X, Y, t, np.sin(lat) * radii[0] * hs, np.sin(lat) * radii[1] * hs, 0 * t, 8, _TILES["skin"]
        )
        add(v, uv, f, gr, (np.full((len(v), 3), _B["head"], dtype=np.int32), np.tile([1.0, 0.0, 0.0], (len(v), 1))))
    if outfit.hair_style != "none":
        n_az = na + 4
        n_lat = int(10 * nl) + 5
        az = np.linspace(-np.pi, np.pi, n_az + 1)
        back = 0.5 * (1 - np.cos(az))  # 0 at the front (az = 0), 1 at the back
        long_hair = outfit.hair_style == "long"
        reach = np.deg2rad(62.0) + back * np.deg2rad(60.0 if long_hair else 48.0)
        reach = np.maximum(reach, np.deg2rad(95.0 if long_hair else 75.0) * (np.abs(np.sin(az)) > 0.7))
        lat = np.linspace(0, 1, n_lat)[:, None] * reach[None, :]
        bulge = 1.0 + (0.16 if long_hair else 0.1)
        x = np.sin(lat) * np.cos(az)[None] * 0.098 * hs * bulge + 0.006 * hs
        y = np.sin(lat) * np.sin(az)[None] * 0.082 * hs * bulge
        z = np.cos(lat) * 0.118 * hs * (1.0 + 0.1)
        if long_hair:
            z = z - 0.06 * hs * np.clip(lat - 1.6, 0, None)
        pts = hc + np.stack([x, y, z], axis=-1).reshape(-1, 3)
        tx, ty = _TILES["hair"] % 4, _TILES["hair"] // 4
        uu = (tx + 0.05 + 0.9 * np.linspace(0, 1, n_az + 1)) / 4
        vv = 1.0 - (ty + 0.05 + 0.9 * np.linspace(0, 1, n_lat)) / 4
        uvh = np.stack(np.broadcast_arrays(uu[None, :], vv[:, None]), axis=-1).reshape(-1, 2)
        faces = []
        for k in range(n_lat - 1):
            a = k * (n_az + 1) + np.arange(n_az)
            c = a + n_az + 1
            faces += [np.stack([a, c, a + 1], axis=1), np.stack([a + 1, c, c + 1], axis=1)]
        F = np.concatenate(faces).astype(np.int32)
        tri = pts[F[len(F) // 2]]
        if np.dot(np.cross(tri[1] - tri[0], tri[2] - tri[0]), tri.mean(axis=0) - hc) < 0:
            F = F[:, ::-1].copy()
        grp = (np.arange(n_lat)[:, None] * n_az + (np.arange(n_az + 1) % n_az)[None]).reshape(-1)
        grp[: n_az + 1] = 0  # the crown is one point
        add(
            pts,
            uvh,
            F,
            grp.astype(np.int32),
            (np.full((len(pts), 3), _B["head"], dtype=np.int32), np.tile([1.0, 0, 0], (len(pts), 1))),
        )

    # arms: skin (where bare), sleeves, hands
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        U = T[_B[f"{side}_upper_arm"]]
        o = U[:3, 3]
        ax = -U[:3, 2]
        ex, ey = U[:3, 0], U[:3, 1] * sgn
        ua, la = shape.upper_arm, shape.lower_arm
        total = ua + la
        arm_prof = [
            (-0.045 * s, 0.02, 0.02, 0.0),
            (-0.03 * s, 0.045, 0.048, 0.0),
            (0.05 * s, 0.05, 0.052, 0.0),
            (ua * 0.6, 0.044, 0.046, 0.0),
            (ua, 0.037, 0.04, 0.0),
            (ua + 0.3 * la, 0.04, 0.037, 0.0),
            (total - 0.02 * s, 0.026, 0.033, 0.0),
            (total + 0.005, 0.022, 0.03, 0.0),
        ]
        P = np.asarray(arm_prof)
        P[:, 1:3] *= s * lg
        P[:, 1:3] = np.maximum(P[:, 1:3], 0.008)

        def arm_weights(dist: FloatArray, side: str = side, ua: float = ua) -> tuple[IntArray, FloatArray]:
            bones, w = _weights_two(dist, _B[f"{side}_upper_arm"], _B[f"{side}_forearm"], ua, 0.09 * s)
            top = np.clip(1.0 - (dist + 0.045 * s) / (0.08 * s), 0.0, 1.0) * 0.4
            bones[:, 2] = _B["torso"]
            w[:, 2] = top
            w /= w.sum(axis=1, keepdims=True)
            return bones, w

        if outfit.sleeves == "short":
            t, ra, rb, sh = _profile([tuple(r) for r in P], int(26 * nl) + 4)
            v, uv, f, gr, dist = _tube(o, ax, ex, ey, t, ra, rb, sh, na // 2 + 4, _TILES["skin"])
            add(v, uv, f, gr, arm_weights(dist))
            end = ua * 0.55
        else:
            end = total - 0.025 * s
        sl = P.copy()
        sl[:, 1:3] += 0.016 if jacket else 0.008
        sl = sl[sl[:, 0] <= end]
        cuff = np.interp(end, P[:, 0], P[:, 1]) + (0.028 if jacket else 0.016)
        sl = np.vstack([sl, [end, cuff, cuff * 1.05, 0.0]])
        t, ra, rb, sh = _profile([tuple(r) for r in sl], int(24 * nl) + 4)
        v, uv, f, gr, dist = _tube(o, ax, ex, ey, t, ra, rb, sh, na // 2 + 4, _TILES["sleeve"], 2.0, (True, False))
        add(v, uv, f, gr, arm_weights(dist))
        # hand: a flat paddle along the forearm's axis, palm facing the body
        W_ = T[_B[f"{side}_hand"]]
        hp = shape.hand
        t, ra, rb, sh = _profile(
            [
                (-0.01, 0.012, 0.026, 0.0),
                (0.03 * s, 0.016, 0.036, 0.0),
                (0.5 * hp, 0.015, 0.042, 0.0),
                (0.8 * hp, 0.011, 0.036, 0.0),
                (hp, 0.005, 0.015, 0.0),
            ],
            int(10 * nl) + 4,
        )
        v, uv, f, gr, dist = _tube(
            W_[:3, 3], -W_[:3, 2], W_[:3, 1], W_[:3, 0], t, ra * s, rb * s, sh, 12, _TILES["skin"], 2.4
        )
        add(v, uv, f, gr, _weights_two(dist, _B[f"{side}_forearm"], _B[f"{side}_hand"], 0.0, 0.04 * s))

    # legs in trousers, and shoes
    for side in ("l", "r"):
        Th = T[_B[f"{side}_thigh"]]
        o = Th[:3, 3]
        ax = -Th[:3, 2]
        L1, L2 = shape.thigh, shape.shin
        flare = 0.012 if outfit.top == "jacket" else 0.0
        lp = np.asarray(
            [
                (-0.06 * s, 0.07, 0.07, 0.0),
                (0.02 * s, 0.088, 0.085, 0.0),
                (0.45 * L1, 0.075, 0.072, 0.0),
                (L1, 0.057, 0.055, 0.0),
                (L1 + 0.3 * L2, 0.062, 0.058, -0.01),
                (L1 + 0.85 * L2, 0.047, 0.045, 0.0),
                (L1 + L2 + 0.01, 0.055 + flare, 0.055 + flare, 0.0),
            ]
        )
        lp[:, 1:3] = lp[:, 1:3] * s * lg + 0.01
        t, ra, rb, sh = _profile([tuple(r) for r in lp], int(30 * nl) + 4)
        v, uv, f, gr, dist = _tube(
            o, ax, Th[:3, 0], Th[:3, 1], t, ra, rb, sh * s, na // 2 + 4, _TILES["trousers"], 2.0, (True, False)
        )
        bones, w = _weights_two(dist, _B[f"{side}_thigh"], _B[f"{side}_shin"], L1, 0.1 * s)
        top = np.clip(1.0 - (dist + 0.06 * s) / (0.1 * s), 0.0, 1.0) * 0.5
        bones[:, 2] = _B["pelvis"]
        w[:, 2] = top
        w /= w.sum(axis=1, keepdims=True)
        add(v, uv, f, gr, (bones, w))
        Ft = T[_B[f"{side}_foot"]]
        ankle = Ft[:3, 3]
        h = shape.ankle_height
        fl = shape.foot
        start = ankle + np.array([-0.07 * s, 0.0, -h * 0.45])
        t, ra, rb, sh = _profile(
            [
                (0.0, 0.02, 0.03, 0.0),
                (0.02 * s, h * 0.62, 0.043, 0.0),
                (0.3 * fl, h * 0.7, 0.047, 0.0),
                (0.75 * fl, h * 0.42, 0.05, -0.012),
                (fl, h * 0.2, 0.035, -0.015),
            ],
            int(10 * nl) + 4,
        )
        v, uv, f, gr, dist = _tube(start, X, Z, Y, t, ra, rb * s * lg, sh, 12, _TILES["shoes"], 3.0)
        bw = _weights_two(dist, _B[f"{side}_foot"], _B[f"{side}_foot"], 0.0, 0.01)
        top = np.clip((v[:, 2] - (ankle[2] + 0.01)) / 0.05, 0.0, 1.0) * 0.6
        bw[0][:, 2] = _B[f"{side}_shin"]
        bw[1][:, 0] = 1.0 - top
        bw[1][:, 1] = 0.0
        bw[1][:, 2] = top
        add(v, uv, f, gr, bw, shoe=True)

    vertices = np.vstack(b.v)
    all_faces: IntArray = np.concatenate(b.f).astype(np.int32)
    groups = np.concatenate(b.groups)
    # welded area-weighted vertex normals
    tri = vertices[all_faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros((b.n_groups, 3))
    for k in range(3):
        np.add.at(acc, groups[all_faces[:, k]], fn)
    normals = acc[groups]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    # a vertex on degenerate faces only (a pole) points away from its part's centre
    lonely = length[:, 0] < 1e-12
    if lonely.any():
        centre = vertices.mean(axis=0)
        normals[lonely] = vertices[lonely] - centre
        length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals /= np.maximum(length, 1e-12)

    tex = np.zeros((_ATLAS, _ATLAS, 3), dtype=np.uint8)
    torso_round = 2 * np.pi * 0.145 * g * s
    arm_round = 2 * np.pi * 0.045 * s * lg

    def put(tile: int, img: NDArray[np.uint8]) -> None:
        tx, ty = tile % 4, tile // 4
        tex[ty * _TILE : (ty + 1) * _TILE, tx * _TILE : (tx + 1) * _TILE] = img

    torso_len = shape.neck_base - hem
    put(_TILES["top"], fabric_tile(outfit.top_fabric, torso_round, torso_len, rng))
    put(_TILES["sleeve"], fabric_tile(outfit.sleeve_fabric, arm_round, shape.upper_arm + shape.lower_arm, rng))
    put(_TILES["trousers"], fabric_tile(outfit.trousers, 2 * np.pi * 0.07 * s, shape.leg_length, rng))
    put(_TILES["skin"], _plain_tile(outfit.skin, rng, 0.02))
    put(_TILES["hair"], _plain_tile(outfit.hair, rng, 0.12))
    put(_TILES["shoes"], _plain_tile(outfit.shoes, rng, 0.05))
    put(_TILES["face"], _face_tile(outfit.skin, rng))
    bones_all = np.concatenate(b.bones).astype(np.int32)
    weights_all = np.concatenate(b.w)
    capture_bones, capture_weights = _capture_weights(vertices - root, bones_all, weights_all, shape)
    return ActorMesh(
        vertices=vertices,
        normals=normals,
        uv=np.vstack(b.uv),
        faces=all_faces,
        bones=bones_all,
        weights=weights_all,
        bind_inverse=np.linalg.inv(T),
        texture=tex,
        shoe=np.concatenate(b.shoe),
        capture_bones=capture_bones,
        capture_weights=capture_weights,
    )


def _smooth(x: FloatArray) -> FloatArray:
    x = np.clip(x, 0.0, 1.0)
    out: FloatArray = x * x * (3 - 2 * x)
    return out


def _capture_weights(
    local: FloatArray, bones: IntArray, weights: FloatArray, shape: ActorShape
) -> tuple[IntArray, FloatArray]:
    """Skinning for a captured skeleton: each vertex's torso weight split between abdomen, chest and clavicle.

    Parameters
    ----------
    local : (V, 3) float array
        Bind-pose vertices relative to the torso centre (the bind pose faces +x, left +y).

    The chest's share rises smoothly over 16 cm about the torso centre's height (below it the
    abdomen carries the torso); the clavicle's share of the chest rises from 6 to 15 cm off the
    midline and over the 10 cm below the shoulder joints, on the vertex's side. The four largest
    weights are kept (no vertex has more than four non-zero).
    """
    s = shape.scale
    z, y = local[:, 2], local[:, 1]
    chest = _smooth((z + 0.08 * s) / (0.16 * s))
    clav = _smooth((np.abs(y) - 0.06 * s) / (0.09 * s)) * _smooth((z - (shape.shoulder_height - 0.14 * s)) / (0.1 * s))
    side = np.where(y >= 0, _B["l_clavicle"], _B["r_clavicle"])
    V = len(local)
    dense = np.zeros((V, len(BONES)))
    rows = np.arange(V)
    for k in range(bones.shape[1]):
        w, bk = weights[:, k], bones[:, k]
        torso = bk == _B["torso"]
        np.add.at(dense, (rows, np.where(torso, _B["spine"], bk)), np.where(torso, w * (1 - chest), w))
        np.add.at(dense, (rows, np.full(V, _B["torso"])), np.where(torso, w * chest * (1 - clav), 0.0))
        np.add.at(dense, (rows, side), np.where(torso, w * chest * clav, 0.0))
    order = np.argsort(-dense, axis=1, kind="stable")[:, :_CAPTURE_SLOTS].astype(np.int32)
    top = np.take_along_axis(dense, order, axis=1)
    out: FloatArray = top / top.sum(axis=1, keepdims=True)
    return order, out


# -- posing -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActorPose:
    """An actor posed over a motion.

    Attributes
    ----------
    transforms : (F, 15, 4, 4) float array
        Bone-to-world transforms (:data:`BONES`).
    segments : (F, 6, 4, 4) float array
        The 13-DOF model's segment transforms with the actor's dimensions.
    angles : (F, 13) float array, radians
        The 13-DOF angles (torso_phi wrapped to [-pi, pi)).
    roots : (F, 3) float array, metres
        The torso centre.
    joints : (F, 8, 3) float array, metres
        The 8 ground-truth locations (:data:`services.body.model.JOINT_NAMES`).
    skeleton : str
        What drove the upper body (:data:`SKELETONS`). With ``"capture"``, ``angles``, ``roots``
        and ``segments`` are the model's closest pose to ``joints``, not exact.
    fit_errors : (F,) float array, metres, or None
        With ``"capture"``: ``d_x`` of Eq. 8 between the model pose's locations and ``joints``.
    """

    transforms: FloatArray
    segments: FloatArray
    angles: FloatArray
    roots: FloatArray
    joints: FloatArray
    skeleton: str = "model"
    fit_errors: FloatArray | None = None


def _frame_from(z_dir: FloatArray, x_hint: FloatArray) -> FloatArray:
    """Rotations ``(F, 3, 3)`` with columns (x, y, z): z along ``z_dir``, x as close to ``x_hint`` as possible."""
    z = z_dir / np.linalg.norm(z_dir, axis=-1, keepdims=True)
    x = x_hint - np.sum(x_hint * z, axis=-1, keepdims=True) * z
    bad = np.linalg.norm(x, axis=-1) < 1e-6
    if bad.any():
        alt = np.cross(z[bad], np.array([0.0, 1.0, 0.0]))
        x[bad] = alt
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def pose_actor(
    shape: ActorShape,
    motion: BodyMotion,
    ground: bool = True,
    mesh: ActorMesh | None = None,
    skeleton: str = "model",
) -> ActorPose:
    """Pose an actor over a motion.

    The pelvis trajectory is scaled by the actor's leg length over the performer's; the upper
    body follows the 13-DOF angles with the actor's dimensions (``skeleton="model"``) or the
    captured skeleton (``"capture"``, :func:`capture_joints`; it needs ``motion.upper``); each
    leg bone takes the motion's direction with the actor's length. With ``ground`` the whole body
    is then moved vertically so that the shoes touch the floor: in every frame
    (``motion.grounded == "frame"``) or by one offset for the clip, its 5th percentile (``"clip"``,
    so that jumps stay). ``mesh`` gives the shoe vertices; without it the lowest of the ankles minus
    the ankle height is used.

    Raises
    ------
    ValueError
        For an unknown ``skeleton``, or ``"capture"`` for a motion without a captured skeleton.
    """
    if skeleton not in SKELETONS:
        raise ValueError(f"skeleton must be one of {SKELETONS}, got {skeleton!r}")
    if skeleton == "capture" and motion.upper is None:
        raise ValueError(f"motion {motion.name!r} has no captured skeleton (procedural motion): use skeleton='model'")
    n = motion.n_frames
    k = shape.leg_length / motion.leg_length
    pelvis = motion.pelvis * k
    body = shape.body_model()
    fit_errors = None
    if skeleton == "model":
        Rt_z = _torso_z(motion.angles)
        root = pelvis + Rt_z * shape.pelvis_drop
        seg = segment_transforms(motion.angles, root, body)
        angles = motion.angles.copy()
    else:
        # imported here: SciPy's optimiser takes seconds to import, and model scenes never need it
        from services.body.fit import fit_pose

        cj = capture_joints(shape, motion, pelvis)
        # the model's closest pose, for the angles file only: the mesh follows the capture
        fit = fit_pose(cj.joints, body, motion.angles, cj.joints[:, 0])
        angles, root, fit_errors = fit.poses, fit.roots, fit.errors
        seg = segment_transforms(angles, root, body)
    T = np.zeros((n, len(BONES), 4, 4))
    T[:, :, 3, 3] = 1.0
    T[:, _B["pelvis"], :3, :3] = motion.pelvis_rot
    T[:, _B["pelvis"], :3, 3] = pelvis
    for name, s_idx in (
        ("torso", 0),
        ("head", 1),
        ("l_upper_arm", 2),
        ("l_forearm", 3),
        ("r_upper_arm", 4),
        ("r_forearm", 5),
    ):
        T[:, _B[name]] = seg[:, s_idx]
    for side, s_idx, k_w in (("l", 3, 0), ("r", 5, 1)):
        fore = seg[:, s_idx]
        hand = fore.copy()
        hand[:, :3, 3] = fore[:, :3, 3] - fore[:, :3, 2] * shape.lower_arm
        hand[:, :3, :3] = fore[:, :3, :3] @ rot_y(-motion.wrists[:, k_w])
        T[:, _B[f"{side}_hand"]] = hand
    # with the model's skeleton abdomen and clavicles are rigid with the chest
    for name in ("spine", "l_clavicle", "r_clavicle"):
        T[:, _B[name]] = T[:, _B["torso"]]
    if skeleton == "capture":
        _capture_bones(T, cj, shape)
    fwd = motion.pelvis_rot[:, :, 0]
    left = motion.pelvis_rot[:, :, 1]
    for k_l, (side, sgn) in enumerate((("l", 1.0), ("r", -1.0))):
        hip = pelvis + left * shape.hip_half_width * sgn
        thigh_d, shin_d, foot_d = motion.legs[:, k_l, 0], motion.legs[:, k_l, 1], motion.legs[:, k_l, 2]
        knee = hip + thigh_d * shape.thigh
        ankle = knee + shin_d * shape.shin
        hint = foot_d + 0.2 * fwd
        T[:, _B[f"{side}_thigh"], :3, :3] = _frame_from(-thigh_d, hint)
        T[:, _B[f"{side}_thigh"], :3, 3] = hip
        T[:, _B[f"{side}_shin"], :3, :3] = _frame_from(-shin_d, hint)
        T[:, _B[f"{side}_shin"], :3, 3] = knee
        # the foot frame: x along the foot, z up; its bind pose points 0.25 rad down
        Rf = _frame_from(np.broadcast_to(np.array([0.0, 0.0, 1.0]), foot_d.shape).copy(), foot_d)
        tilt = np.arcsin(np.clip(-foot_d[:, 2], -1.0, 1.0)) - 0.25
        T[:, _B[f"{side}_foot"], :3, :3] = Rf @ rot_y(tilt)
        T[:, _B[f"{side}_foot"], :3, 3] = ankle
    if ground:
        if mesh is not None:
            lowest = _lowest_shoe(mesh, T)
        else:
            ankles = T[:, [_B["l_foot"], _B["r_foot"]], 2, 3]
            lowest = ankles.min(axis=1) - shape.ankle_height
        dz = -lowest if motion.grounded == "frame" else np.full(n, -float(np.percentile(lowest, 5)))
        T[:, :, 2, 3] += dz[:, None]
        seg = seg.copy()
        seg[:, :, 2, 3] += dz[:, None]
        root = root + np.stack([np.zeros(n), np.zeros(n), dz], axis=1)
    if skeleton == "model":
        joints = joints_from_transforms(seg, body)
    else:
        joints = cj.joints.copy()
        if ground:
            joints[:, :, 2] += dz[:, None]
    angles[:, 0] = wrap_angle(angles[:, 0])
    return ActorPose(
        transforms=T, segments=seg, angles=angles, roots=root, joints=joints, skeleton=skeleton, fit_errors=fit_errors
    )


@dataclass(frozen=True)
class CapturedJoints:
    """The actor's upper-body joints on a captured skeleton (:func:`capture_joints`), world frame, metres.

    Attributes
    ----------
    joints : (F, 8, 3) float array
        The 8 ground-truth locations (:data:`services.body.model.JOINT_NAMES`).
    neck : (F, 3) float array
        The base of the neck.
    upper : UpperBody
        The captured frames and directions they were built from.
    """

    joints: FloatArray
    neck: FloatArray
    upper: UpperBody


def capture_joints(shape: ActorShape, motion: BodyMotion, pelvis: FloatArray) -> CapturedJoints:
    """The captured skeleton at the actor's size: the capture's joints, the actor's bone lengths.

    With ``A, C, Cl, H`` the captured abdomen, chest, clavicle and head frames (columns forward,
    left, up) and ``d`` the captured limb directions:

    * torso (the model's torso centre) ``T = pelvis + pelvis_drop A_up``: on the captured lower spine;
    * base of the neck ``N = T + neck_base C_up``;
    * shoulders ``N + Cl (0, +-shoulder_half_width, shoulder_height - neck_base)``: where the
      model puts them in the neutral pose, turned with the captured clavicle (a shrug lifts them);
    * elbows ``shoulder + upper_arm d_upper``, wrists ``elbow + lower_arm d_fore``;
    * head centre ``N + head_center H_up``.

    These mean what the model's joints mean (:mod:`services.body.model`: the torso centre
    ``pelvis_drop`` above the hips and ``neck_base`` below the neck, the head centre
    ``head_center`` above the neck base), so that a neutral capture gives the model's layout.

    Parameters
    ----------
    pelvis : (F, 3) float array, metres
        The actor's hip-joint centre (the motion's, scaled to the actor).
    """
    u = motion.upper
    if u is None:
        raise ValueError(f"motion {motion.name!r} has no captured skeleton")
    torso = pelvis + shape.pelvis_drop * u.abdomen[:, :, 2]
    neck = torso + shape.neck_base * u.chest[:, :, 2]
    drop = shape.shoulder_height - shape.neck_base
    shoulders, elbows, wrists = [], [], []
    for k, sgn in enumerate((1.0, -1.0)):
        sh = neck + u.clavicles[:, k] @ np.array([0.0, sgn * shape.shoulder_half_width, drop])
        el = sh + shape.upper_arm * u.limbs[:, k, 0]
        shoulders.append(sh)
        elbows.append(el)
        wrists.append(el + shape.lower_arm * u.limbs[:, k, 1])
    head = neck + shape.head_center * u.head[:, :, 2]
    joints = np.stack([torso, head, shoulders[0], elbows[0], wrists[0], shoulders[1], elbows[1], wrists[1]], axis=1)
    return CapturedJoints(joints, neck, u)


def _aligning(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotations ``(F, 3, 3)`` turning unit vectors ``a`` into ``b`` (``(F, 3)`` each)."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=1)
    K = np.zeros((len(a), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    opposite = c < -1.0 + 1e-9
    out: FloatArray = np.eye(3) + K + (K @ K) / np.where(opposite, 1.0, 1.0 + c)[:, None, None]
    if opposite.any():
        # half a turn about any axis across a
        ax = np.cross(a[opposite], np.array([1.0, 0.0, 0.0]))
        weak = np.linalg.norm(ax, axis=1) < 1e-6
        ax[weak] = np.cross(a[opposite][weak], np.array([0.0, 1.0, 0.0]))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        out[opposite] = 2 * np.einsum("fi,fj->fij", ax, ax) - np.eye(3)
    return out


def _capture_bones(T: FloatArray, cj: CapturedJoints, shape: ActorShape) -> None:
    """Set the upper-body bones of ``T`` (in place) from the captured skeleton.

    Torso, abdomen and clavicle bones pivot where their bind pose needs them to (the chest and the
    abdomen about the torso centre, each clavicle about the base of the neck); each arm bone starts
    at its captured joint with the captured joint's orientation, turned the least that puts it
    along the captured bone (the joint's frame and its bone need not agree exactly after the
    calibration).
    """
    nb = shape.neck_base
    torso = cj.joints[:, 0]
    u = cj.upper
    T[:, _B["torso"], :3, :3] = u.chest
    T[:, _B["torso"], :3, 3] = torso
    T[:, _B["spine"], :3, :3] = u.abdomen
    T[:, _B["spine"], :3, 3] = torso
    T[:, _B["head"], :3, :3] = u.head
    T[:, _B["head"], :3, 3] = cj.neck
    for k, side in enumerate("lr"):
        cl = u.clavicles[:, k]
        T[:, _B[f"{side}_clavicle"], :3, :3] = cl
        T[:, _B[f"{side}_clavicle"], :3, 3] = cj.neck - nb * cl[:, :, 2]
        for b, name in enumerate((f"{side}_upper_arm", f"{side}_forearm", f"{side}_hand")):
            R = u.arms[:, k, b]
            T[:, _B[name], :3, :3] = _aligning(R[:, :, 2], -u.limbs[:, k, b]) @ R
        T[:, _B[f"{side}_upper_arm"], :3, 3] = cj.joints[:, 2 + 3 * k]
        T[:, _B[f"{side}_forearm"], :3, 3] = cj.joints[:, 3 + 3 * k]
        T[:, _B[f"{side}_hand"], :3, 3] = cj.joints[:, 4 + 3 * k]


def _torso_z(angles: FloatArray) -> FloatArray:
    """The torso's up axis ``(F, 3)`` for ``R = Rz(phi) Ry(theta) Rx(psi)``."""
    phi, theta, psi = angles[:, 0], angles[:, 1], angles[:, 2]
    return np.stack(
        [
            np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi),
            np.sin(phi) * np.sin(theta) * np.cos(psi) - np.cos(phi) * np.sin(psi),
            np.cos(theta) * np.cos(psi),
        ],
        axis=1,
    )


def _lowest_shoe(mesh: ActorMesh, T: FloatArray) -> FloatArray:
    idx = np.flatnonzero(mesh.shoe)
    M = T @ mesh.bind_inverse[None]
    v = np.hstack([mesh.vertices[idx], np.ones((len(idx), 1))])
    Mb = M[:, mesh.bones[idx]]  # (F, n, 3, 4, 4)
    z = np.einsum("fnkj,nj,nk->fn", Mb[:, :, :, 2, :], v, mesh.weights[idx])
    out: FloatArray = z.min(axis=1)
    return out


def skin(mesh: ActorMesh, transforms: FloatArray, capture: bool = False) -> tuple[FloatArray, FloatArray]:
    """Linear blend skinning of one frame.

    Parameters
    ----------
    transforms : (18, 4, 4) float array
        Bone-to-world transforms of the frame (:data:`BONES`).
    capture : bool
        Use the articulated torso's weights (a pose of a captured skeleton).

    Returns
    -------
    vertices, normals : (V, 3) float arrays, world frame
    """
    bones, weights = (mesh.capture_bones, mesh.capture_weights) if capture else (mesh.bones, mesh.weights)
    M = transforms @ mesh.bind_inverse
    Mv = np.einsum("vk,vkij->vij", weights, M[bones])
    verts = np.einsum("vij,vj->vi", Mv[:, :3, :3], mesh.vertices) + Mv[:, :3, 3]
    nrm = np.einsum("vij,vj->vi", Mv[:, :3, :3], mesh.normals)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return verts, nrm


@dataclass(frozen=True)
class Actor:
    """A person to render: shape, outfit, mesh and the seed that made them."""

    shape: ActorShape
    outfit: Outfit
    mesh: ActorMesh
    seed: int

    def to_dict(self) -> dict[str, object]:
        return {"seed": self.seed, "shape": self.shape.to_dict(), "outfit": self.outfit.to_dict()}


def random_actor(seed: int, detail: str = "high") -> Actor:
    """A random actor (proportions about +-10 %, random outfit) from a seed."""
    rng = np.random.default_rng(seed)
    shape = random_shape(rng)
    outfit = random_outfit(rng)
    return Actor(shape=shape, outfit=outfit, mesh=build_mesh(shape, outfit, seed=seed, detail=detail), seed=seed)
