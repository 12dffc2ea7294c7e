"""Benchmark sequences: presets, motion selection and placement, and writing sequences to disk.

Presets (:data:`PRESETS`):

* ``smoke``: one 2 s sequence of procedural motion (no data needed), for tests and the demo; its
  person walks first (then waves and turns in longer cuts).
* ``station12``: 12 sequences of about 10 s drawn from the *benchmark* clips of the split file
  (:data:`SPLIT_FILE`), each a chain of clips (walking, turning, waving, pointing and other
  gesticulation) following a fixed recipe; sequences 2 and 7 chain turning clips until the torso
  has turned through more than 360 degrees.
* ``train``: the *training* clips, chained into sequences of about 10 s, every clip used once.

Each sequence gets its own random actor(s), environment, sensors and background people, all
drawn from one seed derived from the preset's seed and the sequence's index, so a preset and a
seed always give the same sequences.

Two kinds of scene (:data:`KINDS`, recorded in ``synth.json``):

* ``capture`` (the default for motion capture: ``station12``, ``train``, ``--mocap``): the
  captured skeleton drives each actor's whole upper body (spine, clavicles, arms, head as
  captured; :func:`services.scene.actor.capture_joints`) and the ground truth is its joints;
  ``groundtruth_angles.json`` holds the model's closest poses and their errors; the sun casts
  shadows on the floor; and some background people (:func:`crossing_walkers`) walk between a
  camera and a person of interest, hiding them in that view.
* ``model`` (the earlier scenes, and ``smoke``, whose motion is procedural): the 13-DOF angles
  drive the upper body exactly, soft contact shadows, background people only beyond the cameras.
  The same preset and seed give the earlier scenes byte for byte.

Sequences are written in the format of :mod:`services.io.sequence` plus ``groundtruth_angles.json``
(the true 13-DOF angles and roots, and each person's body dimensions) and ``synth.json`` (how the
sequence was made). Every sequence is written into a temporary sibling folder and renamed when
complete.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from services.body.model import JOINT_NAMES, POSE_NAMES
from services.geometry.camera import Rig
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from services.io.files import write_json
from services.io.sequence import GroundTruth, write_groundtruth
from services.motion.clips import MOCAP_SUFFIXES, load_clip
from services.motion.procedural import procedural_motion
from services.motion.retarget import retarget
from services.motion.track import BodyMotion, concatenate

if TYPE_CHECKING:
    from services.scene.actor import Actor, ActorPose
    from services.scene.background import Environment

FloatArray = NDArray[np.float64]

PRESETS: tuple[str, ...] = ("smoke", "station12", "train")
KINDS: tuple[str, ...] = ("capture", "model")
SPLIT_FILE = Path(__file__).resolve().parents[1] / "motion" / "split.json"
DEFAULT_FPS = 20.0
AREA_RADIUS = 1.5
"""People of interest stay within this distance (metres) of the area's centre where the motion allows."""

STATION12_RECIPES: tuple[tuple[str, ...], ...] = (
    ("walk", "wave", "turn"),
    ("spin-left",),
    ("wave", "point", "walk"),
    ("raise", "walk", "wave"),
    ("gesture", "wave", "turn"),
    ("walk", "point", "raise"),
    ("wave", "turn", "walk"),
    ("spin-right",),
    ("point", "wave", "raise"),
    ("turn", "gesture", "wave"),
    ("walk", "raise", "point"),
    ("turn", "wave", "walk"),
)
"""The kinds of clip each station12 sequence chains (see :func:`clip_kind`)."""


def clip_kind(name: str) -> str:
    """The kind of a clip from its file name: wave, raise, point, gesture, turn-left/right, turn, walk, run or other."""
    n = name.lower()
    if "turn-left" in n:
        return "turn-left"
    if "turn-right" in n:
        return "turn-right"
    if n.startswith("01_01"):
        return "turn"
    if any(k in n for k in ("wave", "bye", "call")):
        return "wave"
    if "raise" in n:
        return "raise"
    if any(k in n for k in ("guide", "respond")):
        return "point"
    if any(k in n for k in ("punch", "bow", "kick")):
        return "gesture"
    if "run" in n:
        return "run"
    if any(k in n for k in ("walk", "02_01")):
        return "walk"
    return "other"


def read_split(path: str | os.PathLike[str] = SPLIT_FILE) -> dict[str, list[str]]:
    """The training and benchmark clip lists (paths relative to ``<data>/mocap``)."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), list) for k in ("train", "benchmark")):
        raise ValueError(f"{path}: expected an object with 'train' and 'benchmark' lists")
    overlap = {Path(p).stem for p in doc["train"]} & {Path(p).stem for p in doc["benchmark"]}
    if overlap:
        raise ValueError(f"{path}: clips in both train and benchmark: {sorted(overlap)}")
    return {"train": list(doc["train"]), "benchmark": list(doc["benchmark"])}


def resolve_data_dir(option: str | os.PathLike[str] | None) -> Path | None:
    """The data folder: ``option``, else ``POSETRELLIS_DATA``, else ``../shared/data`` beside the repository."""
    if option:
        p = Path(option)
        if not p.is_dir():
            raise ValueError(f"--data {p}: no such folder")
        return p
    env = os.environ.get("POSETRELLIS_DATA")
    if env:
        p = Path(env)
        if not p.is_dir():
            raise ValueError(f"POSETRELLIS_DATA={env}: no such folder")
        return p
    p = Path(__file__).resolve().parents[2].parent / "shared" / "data"
    return p if p.is_dir() else None


# -- options and plans ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SynthOptions:
    """What to make.

    Attributes
    ----------
    preset : str
    seed : int
    rig : Rig or None
        Replaces the preset's cameras (its fps, if any, replaces the preset's frame rate).
    mocap_dir : Path or None
        Replaces the preset's clips: one sequence per motion-capture file in the folder.
    seconds : float or None
        Cap on each sequence's length.
    people : int
        People of interest per scene.
    data_dir : Path or None
        The real data folder (motion capture and backgrounds); procedural fallbacks without it.
    empty_frames : int
        Empty-scene frames per camera written to ``background/``.
    distractors : tuple of int
        Range (low, high inclusive) of the number of background people per sequence (beyond the
        cameras; crossing walkers come on top in ``capture`` scenes).
    kind : str or None
        ``"capture"`` or ``"model"`` (:data:`KINDS`); None: ``model`` for ``smoke`` (procedural
        motion), else ``capture``.
    """

    preset: str = "smoke"
    seed: int = 0
    rig: Rig | None = None
    mocap_dir: Path | None = None
    seconds: float | None = None
    people: int = 1
    data_dir: Path | None = None
    empty_frames: int = 0
    distractors: tuple[int, int] = (1, 3)
    kind: str | None = None

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; presets are {', '.join(PRESETS)}")
        if self.seconds is not None and not (np.isfinite(self.seconds) and self.seconds > 0):
            raise ValueError(f"--seconds must be a positive number, got {self.seconds}")
        if not 1 <= self.people <= 6:
            raise ValueError(f"--people must be between 1 and 6, got {self.people}")
        if self.empty_frames < 0:
            raise ValueError(f"--empty-frames must not be negative, got {self.empty_frames}")
        if self.seed < 0:
            raise ValueError(f"--seed must not be negative, got {self.seed}")
        if self.kind is not None and self.kind not in KINDS:
            raise ValueError(f"--kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind == "capture" and self.preset == "smoke" and self.mocap_dir is None:
            raise ValueError(
                "--kind capture needs motion capture, and smoke's motion is procedural: "
                "use station12, train or --mocap DIR (or --kind model)"
            )

    @property
    def scene_kind(self) -> str:
        """The kind of scene to make (``kind``, or the preset's default)."""
        if self.kind is not None:
            return self.kind
        return "model" if self.preset == "smoke" and self.mocap_dir is None else "capture"

    @property
    def fps(self) -> float:
        return float(self.rig.fps) if self.rig is not None and self.rig.fps else DEFAULT_FPS


@dataclass
class SequencePlan:
    """One sequence to render: its name, seed and the motion of each person of interest."""

    name: str
    seed: int
    motions: list[BodyMotion]
    clips: list[list[str]] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return min(m.n_frames for m in self.motions)


def _seed(base: int, *keys: int) -> int:
    return int(np.random.SeedSequence([base, *keys]).generate_state(1)[0])


def _path_length(m: BodyMotion) -> FloatArray:
    out: FloatArray = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(m.pelvis[:, :2], axis=0), axis=1))])
    return out


def crop_clip(m: BodyMotion, rng: np.random.Generator, max_path: float = 2.5, max_seconds: float = 6.0) -> BodyMotion:
    """A random window of a clip that walks at most ``max_path`` metres and lasts at most ``max_seconds``."""
    n = m.n_frames
    s = _path_length(m)
    max_n = int(max_seconds * m.fps)
    min_n = min(n, int(1.5 * m.fps))
    starts: list[int] = []
    while True:
        starts = [i for i in range(n - min_n + 1) if s[i + min_n - 1] - s[i] <= max_path]
        # fast motion (running) covers the distance in less than 1.5 s: take a shorter window
        if starts or min_n <= max(2, int(0.5 * m.fps)):
            break
        min_n -= 1
    starts = starts or [0]
    i0 = int(rng.choice(starts))
    i1 = i0 + min_n
    while i1 < n and i1 - i0 < max_n and s[i1] - s[i0] <= max_path:
        i1 += 1
    return m.frames(i0, max(i1, i0 + 1))


def steer_chain(
    parts: list[BodyMotion], rng: np.random.Generator, turn_sign: float = 0.0, radius: float = AREA_RADIUS
) -> BodyMotion:
    """Chain motions, choosing at each join the turn that keeps the pelvis path compact.

    ``turn_sign`` > 0 (< 0) favours turning left (right) at the joins, to keep a spin going.
    """
    p0 = parts[0].pelvis[0] * np.array([1.0, 1.0, 0.0])
    m = parts[0].transformed(float(rng.uniform(-np.pi, np.pi)), -p0, about=p0)
    for nxt in parts[1:]:
        best: tuple[float, BodyMotion] | None = None
        for d in np.deg2rad(np.arange(-120.0, 121.0, 20.0)):
            k0 = m.n_frames - max(1, min(round(0.5 * m.fps), m.n_frames - 1, nxt.n_frames - 1))
            yaw = float(m.heading[k0] - nxt.heading[0] + d)
            joined = concatenate(m, nxt, yaw=yaw)
            xy = joined.pelvis[:, :2]
            # half the diagonal of the path's bounding box: the radius it needs once centred
            r = 0.5 * float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0)))
            cost = max(0.0, r - radius) * 10.0 + r * 0.3 + 0.2 * abs(d) - 0.25 * turn_sign * d
            if best is None or cost < best[0]:
                best = (cost, joined)
        if best is not None:
            m = best[1]
    return m


def _centre(m: BodyMotion, rng: np.random.Generator, centre: FloatArray, radius: float) -> BodyMotion:
    """Turn and move a motion so that its pelvis path fits best in a disc about ``centre``."""
    best: tuple[float, BodyMotion] | None = None
    mid = 0.5 * (m.pelvis[:, :2].max(axis=0) + m.pelvis[:, :2].min(axis=0))
    for yaw in np.linspace(0, 2 * np.pi, 12, endpoint=False) + rng.uniform(0, np.pi / 6):
        cand = m.transformed(float(yaw), np.zeros(3), about=np.array([mid[0], mid[1], 0.0]))
        xy = cand.pelvis[:, :2]
        shift = centre - 0.5 * (xy.max(axis=0) + xy.min(axis=0))
        r = float(np.linalg.norm(xy + shift - centre, axis=1).max())
        if best is None or r < best[0]:
            best = (r, cand.transformed(0.0, np.array([shift[0], shift[1], 0.0])))
    if best is None:
        raise ValueError("no placement candidates")
    return best[1]


def _fit_length(m: BodyMotion, n: int) -> BodyMotion:
    """Exactly ``n`` frames: cut, or hold the last frame."""
    if m.n_frames >= n:
        return m.frames(0, n)
    return m.take(np.concatenate([np.arange(m.n_frames), np.full(n - m.n_frames, m.n_frames - 1)]))


def place_people(motions: list[BodyMotion], rng: np.random.Generator, n: int) -> list[BodyMotion]:
    """Place people in the area: one in the middle, several spread so that they keep apart."""
    motions = [_fit_length(m, n) for m in motions]
    if len(motions) == 1:
        return [_centre(motions[0], rng, np.zeros(2), AREA_RADIUS)]
    best: tuple[float, list[BodyMotion]] | None = None
    for _ in range(8):
        a0 = rng.uniform(0, 2 * np.pi)
        ring = 1.1 if len(motions) <= 3 else 1.3
        placed = []
        for k, m in enumerate(motions):
            a = a0 + 2 * np.pi * k / len(motions)
            c = ring * np.array([np.cos(a), np.sin(a)])
            placed.append(_centre(m, rng, c, AREA_RADIUS / 2))
        P = np.stack([p.pelvis[:, :2] for p in placed])
        dmin = min(
            float(np.linalg.norm(P[i] - P[j], axis=1).min()) for i in range(len(P)) for j in range(i + 1, len(P))
        )
        if best is None or dmin > best[0]:
            best = (dmin, placed)
    if best is None:
        raise ValueError("no placement candidates")
    return best[1]


class _ClipCache:
    def __init__(self, mocap_root: Path, fps: float) -> None:
        self.root = mocap_root
        self.fps = fps
        self._cache: dict[str, BodyMotion] = {}

    def get(self, rel: str) -> BodyMotion:
        if rel not in self._cache:
            path = self.root / rel
            if not path.is_file():
                raise ValueError(f"{path}: clip named in the split file is missing")
            self._cache[rel] = retarget(load_clip(path), self.fps)
        return self._cache[rel]


def _chain_recipe(
    recipe: tuple[str, ...], pool: list[str], clips: _ClipCache, rng: np.random.Generator, seconds: float
) -> tuple[BodyMotion, list[str]]:
    by_kind: dict[str, list[str]] = {}
    for rel in pool:
        by_kind.setdefault(clip_kind(Path(rel).stem), []).append(rel)
    by_kind.setdefault("turn", [])
    by_kind["turn"] = by_kind["turn"] + by_kind.get("turn-left", []) + by_kind.get("turn-right", [])

    def pick(kind: str) -> str:
        cands = by_kind.get(kind) or by_kind.get("wave") or pool
        return str(cands[int(rng.integers(len(cands)))])

    names: list[str] = []
    parts: list[BodyMotion] = []
    if recipe[0].startswith("spin"):
        sign = 1.0 if recipe[0].endswith("left") else -1.0
        kind = "turn-left" if sign > 0 else "turn-right"
        turned = 0.0
        while turned < 2 * np.pi + 0.5 or sum(p.duration for p in parts) < seconds - 1.0:
            rel = pick(kind) if turned < 2 * np.pi + 0.5 else pick("wave")
            part = crop_clip(clips.get(rel), rng, max_path=2.5, max_seconds=4.0)
            parts.append(part)
            names.append(Path(rel).name)
            turned += abs(float(part.angles[-1, 0] - part.angles[0, 0]))
            if len(parts) > 8:
                break
        m = steer_chain(parts, rng, turn_sign=sign)
        # keep the whole turn even where it runs past the nominal length
        phi = m.angles[:, 0] - m.angles[0, 0]
        done = np.flatnonzero(np.abs(phi) >= 2 * np.pi + 0.3)
        n = max(int(seconds * m.fps), int(done[0]) + 10 if done.size else m.n_frames)
        return m.frames(0, min(n, m.n_frames)), names
    k = 0
    while sum(p.duration for p in parts) < seconds + 1.0:
        rel = pick(recipe[k % len(recipe)])
        parts.append(crop_clip(clips.get(rel), rng))
        names.append(Path(rel).name)
        k += 1
    m = steer_chain(parts, rng)
    return m.frames(0, min(m.n_frames, int(seconds * m.fps))), names


def plan_sequences(options: SynthOptions) -> list[SequencePlan]:
    """The sequences a preset (and the options over it) stands for, with their motions.

    Raises
    ------
    ValueError
        If the preset needs motion capture that cannot be found.
    """
    fps = options.fps
    plans: list[SequencePlan] = []
    if options.mocap_dir is not None:
        folder = Path(options.mocap_dir)
        if not folder.is_dir():
            raise ValueError(f"--mocap {folder}: no such folder")
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MOCAP_SUFFIXES and p.is_file())
        if not files:
            raise ValueError(f"--mocap {folder}: no .bvh or .amc files in it")
        for k, f in enumerate(files):
            seed = _seed(options.seed, 3, k)
            m = retarget(load_clip(f), fps)
            if options.seconds:
                m = m.frames(0, max(1, min(m.n_frames, round(options.seconds * fps))))
            motions = [m] + [
                procedural_motion(m.duration + 0.1, fps, seed=_seed(seed, j), name=f"procedural{j}")
                for j in range(1, options.people)
            ]
            plans.append(SequencePlan(f.stem, seed, motions, [[f.name]] + [[mm.source] for mm in motions[1:]]))
        return plans

    def cap(s: float) -> float:
        return min(s, options.seconds) if options.seconds else s

    if options.preset == "smoke":
        seed = _seed(options.seed, 0, 0)
        seconds = cap(2.0)
        motions = [
            procedural_motion(
                seconds,
                fps,
                seed=_seed(seed, j),
                # walking first: a person who never leaves their place cannot be told from the
                # background without empty-scene frames, and smoke is made without them
                actions=("walk", "wave", "turn360") if j == 0 else None,
                name=f"procedural{j}",
            )
            for j in range(options.people)
        ]
        plans.append(SequencePlan("smoke_000", seed, motions, [[m.source] for m in motions]))
        return plans

    data = options.data_dir
    if data is None or not (data / "mocap").is_dir():
        raise ValueError(
            f"preset {options.preset!r} needs the motion-capture clips in <data>/mocap: "
            "pass --data DIR or set POSETRELLIS_DATA (or use --mocap DIR)"
        )
    split = read_split()
    clips = _ClipCache(data / "mocap", fps)
    if options.preset == "station12":
        pool = split["benchmark"]
        for k, recipe in enumerate(STATION12_RECIPES):
            seed = _seed(options.seed, 1, k)
            rng = np.random.default_rng(seed)
            m0, names0 = _chain_recipe(recipe, pool, clips, rng, 10.0)
            motions, names = [m0], [names0]
            for _ in range(1, options.people):
                other = tuple(str(x) for x in rng.choice(["wave", "walk", "point", "turn", "raise"], size=3))
                mj, nj = _chain_recipe(other, pool, clips, rng, m0.duration + 1.0)
                motions.append(mj)
                names.append(nj)
            if options.seconds:
                n = max(1, round(cap(m0.duration) * fps))
                motions = [mm.frames(0, min(n, mm.n_frames)) for mm in motions]
            plans.append(SequencePlan(f"station12_{k:03d}", seed, motions, names))
        return plans

    # train: every training clip once (a window of it, as in station12), chained into sequences of about 10 s
    rng = np.random.default_rng(_seed(options.seed, 2, 999))
    order = [str(x) for x in rng.permutation(split["train"])]
    cropped = [(rel, crop_clip(clips.get(rel), rng)) for rel in order]
    groups: list[list[tuple[str, BodyMotion]]] = [[]]
    total = 0.0
    for rel, part in cropped:
        if total + part.duration > 10.5 and groups[-1]:
            groups.append([])
            total = 0.0
        groups[-1].append((rel, part))
        total += part.duration - 0.5
    for k, group in enumerate(groups):
        seed = _seed(options.seed, 2, k)
        grng = np.random.default_rng(seed)
        m0 = steer_chain([part for _, part in group], grng)
        motions = [m0]
        names = [[Path(rel).name for rel, _ in group]]
        for _ in range(1, options.people):
            mj, nj = _chain_recipe(("walk", "wave", "turn"), split["train"], clips, grng, m0.duration + 1.0)
            motions.append(mj)
            names.append(nj)
        if options.seconds:
            n = max(1, round(cap(m0.duration) * fps))
            motions = [mm.frames(0, min(n, mm.n_frames)) for mm in motions]
        plans.append(SequencePlan(f"train_{k:03d}", seed, motions, names))
    return plans


# -- rendering and writing ------------------------------------------------------------------------------------
ANGLES_ABOUT = (
    "The true 13-DOF pose of each person: 'angles' in the order of 'pose_names' (radians; the model "
    "of services.body.model, torso_phi wrapped to [-pi, pi)), 'root' the torso centre (metres, world "
    "frame). The rendered actor's upper body is driven by exactly these angles, with its own "
    "dimensions ('body', the fields of services.body.model.BodyModel): forward_kinematics(angles, root, "
    "BodyModel(**body)) reproduces groundtruth.json. The actor's other features (spine and pelvis, "
    "legs, hands, clothing) are not part of the model."
)
ANGLES_ABOUT_CAPTURE = (
    "The 13-DOF model pose closest to each person's true joints: 'angles' in the order of 'pose_names' "
    "(radians; the model of services.body.model, within its joint limits, torso_phi wrapped to "
    "[-pi, pi)), 'root' the model's torso centre (metres, world frame), fitted by least squares to "
    "groundtruth.json with the actor's dimensions ('body', the fields of services.body.model.BodyModel). "
    "An approximation: the actor's upper body is driven by the captured skeleton (bending spine, "
    "clavicles, arms and head as captured), which the model cannot always follow; 'fit_error_m' is "
    "d_x of Eq. 8 between forward_kinematics(angles, root, BodyModel(**body)) and groundtruth.json, "
    "and each person's 'fit_error_cm' summarises it."
)
CROSSINGS = (0.4, 0.7)
"""A crossing walker passes this fraction of the way (range) from the camera to the person."""
CROSSING_CLEARANCE = 0.8
"""Metres a crossing walker keeps from every person of interest (pelvis to pelvis) at all times."""


def _write_png(path: Path, img: NDArray[Any], params: list[int] | None = None, ext: str = ".png") -> None:
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(img), params or [])
    if not ok:
        raise ValueError(f"could not encode {path}")
    path.write_bytes(buf.tobytes())


@dataclass(frozen=True)
class Crossing:
    """A background person walking between a camera and a person of interest.

    Attributes
    ----------
    camera : int
        Index of the camera in the rig.
    person : int
        The person of interest passed in front of.
    frame : int
        When the walker is on the line of sight.
    fraction : float
        Where on it, from the camera (0) to the person (1).
    visible : (F,) bool array
        The frames in which the walker is in the scene (inside the backdrop ring).
    """

    camera: int
    person: int
    frame: int
    fraction: float
    visible: NDArray[np.bool_]

    def to_dict(self, rig: Rig) -> dict[str, Any]:
        return {
            "camera": rig.cameras[self.camera].name,
            "person": self.person,
            "frame": self.frame,
            "fraction": round(self.fraction, 3),
        }


def crossing_walkers(
    rng: np.random.Generator,
    rig: Rig,
    people: list[FloatArray],
    fps: float,
    seed: int,
    ring: float,
    count: int,
) -> list[tuple[Actor, ActorPose, Crossing]]:
    """Background people who walk straight across a camera's line of sight to a person of interest.

    For each of ``count`` walkers a camera, a person, a frame (within the middle 80 % of the
    sequence) and a point :data:`CROSSINGS` of the way from the camera to the person (on the floor)
    are drawn, and a straight walk across that line of sight (within 23 degrees of square to it)
    that passes the point at that frame; a walk coming nearer than :data:`CROSSING_CLEARANCE` to
    any person of interest at any time is drawn again (up to 12 tries, then that walker is left
    out). The walker is in the scene while it is inside ``ring`` metres of the centre.

    Parameters
    ----------
    people : list of (F, 2) float arrays
        Each person of interest's hip-joint centre on the floor per frame, metres.
    ring : float, metres
        Radius inside which the walkers are in the scene (inside the backdrop panels).

    Returns
    -------
    list of (Actor, ActorPose, Crossing)
    """
    from services.scene.actor import pose_actor, random_actor

    n = min(len(p) for p in people)
    out = []
    for c in range(count):
        actor = random_actor(_seed(seed, 95, c), detail="low")
        for attempt in range(12):
            k = int(rng.integers(len(rig)))
            j = int(rng.integers(len(people)))
            frame = int(rng.integers(int(0.1 * n), max(int(0.9 * n), int(0.1 * n) + 1)))
            lam = float(rng.uniform(*CROSSINGS))
            cam_xy = rig.cameras[k].center[:2]
            person = people[j][frame]
            point = cam_xy + lam * (person - cam_xy)
            sight = (person - cam_xy) / max(float(np.linalg.norm(person - cam_xy)), 1e-9)
            across = np.array([-sight[1], sight[0]]) * (1.0 if rng.random() < 0.5 else -1.0)
            heading = float(np.arctan2(across[1], across[0]) + rng.uniform(-0.4, 0.4))
            motion = procedural_motion(
                n / fps + 0.1,
                fps,
                seed=_seed(seed, 96, c, attempt),
                actions=("walk",),
                steer=False,
                start=np.zeros(2),
                heading=heading,
                name=f"crossing{c}",
            )
            # the pose scales the pelvis path by the actor's leg length: move the motion so that the
            # posed walker is on the line of sight at the frame
            scale = actor.shape.leg_length / motion.leg_length
            shift = point / scale - motion.pelvis[frame, :2]
            motion = motion.transformed(0.0, np.array([shift[0], shift[1], 0.0]))
            pose = pose_actor(actor.shape, motion, mesh=actor.mesh)
            xy = pose.transforms[:n, 0, :2, 3]
            if min(float(np.linalg.norm(xy - p[:n], axis=1).min()) for p in people) < CROSSING_CLEARANCE:
                continue
            visible = np.linalg.norm(pose.transforms[:, 0, :2, 3], axis=1) < ring
            out.append((actor, pose, Crossing(k, j, frame, lam, visible)))
            break
    return out


def _ring_radius(env: Environment) -> float:
    """The nearest distance of the backdrop panels from the centre, less 0.3 m."""
    d = []
    for p in env.panels:
        a = p.corner[:2]
        b = a + p.direction[:2] * p.width
        t = np.clip(np.dot(-a, b - a) / max(float(np.dot(b - a, b - a)), 1e-12), 0.0, 1.0)
        d.append(float(np.linalg.norm(a + t * (b - a))))
    return min(d) - 0.3 if d else 6.0


def render_sequence(
    plan: SequencePlan,
    folder: Path,
    rig: Rig,
    data_dir: Path | None,
    empty_frames: int = 0,
    distractors: tuple[int, int] = (1, 3),
    progress: Callable[[int], None] | None = None,
    meta: dict[str, Any] | None = None,
    kind: str = "model",
) -> dict[str, Any]:
    """Render one planned sequence into ``folder`` (which must be empty or absent).

    ``kind`` is ``"capture"`` or ``"model"`` (:data:`KINDS`); people whose motion has no captured
    skeleton (procedural motion) are driven by the model in either.

    Returns the ``synth.json`` document written.
    """
    from services.scene.actor import pose_actor, random_actor
    from services.scene.background import build_environment, find_backgrounds
    from services.scene.render import SceneRenderer, SensorModel, apply_sensor

    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    capture = kind == "capture"
    started = time.perf_counter()
    fps = float(rig.fps or DEFAULT_FPS)
    rig = Rig(cameras=rig.cameras, fps=fps)
    rng = np.random.default_rng(plan.seed)
    n = plan.n_frames
    motions = place_people([m for m in plan.motions], rng, n)
    actors = [random_actor(_seed(plan.seed, 10 + j)) for j in range(len(motions))]
    skeletons = ["capture" if capture and m.upper is not None else "model" for m in motions]
    poses = [
        pose_actor(a.shape, m, mesh=a.mesh, skeleton=sk) for a, m, sk in zip(actors, motions, skeletons, strict=True)
    ]
    library = find_backgrounds(data_dir)
    duration = (n + empty_frames) / fps
    cam_dirs = [c.center[:2] / np.linalg.norm(c.center[:2]) for c in rig.cameras if np.linalg.norm(c.center[:2]) > 0]
    train_side = None
    if cam_dirs:
        d = -cam_dirs[int(rng.integers(len(cam_dirs)))]
        train_side = float(np.arctan2(d[1], d[0]) + rng.uniform(-0.3, 0.3))
    env = build_environment(rng, library, duration, train_side=train_side, train=bool(rng.random() < 0.8))
    extras: list[tuple[Actor, ActorPose, NDArray[np.bool_]]] = []
    lo, hi = distractors
    for j in range(int(rng.integers(lo, hi + 1)) if hi >= lo else 0):
        az = float(rng.uniform(-np.pi, np.pi))
        dist = float(rng.uniform(4.4, 4.9))
        normal = np.array([np.cos(az), np.sin(az)])
        tangent = np.array([-np.sin(az), np.cos(az)]) * (1.0 if rng.random() < 0.5 else -1.0)
        start = normal * dist - tangent * float(rng.uniform(0.3, 0.7)) * max(1.25 * duration, 4.0)
        dm = procedural_motion(
            duration + 0.1,
            fps,
            seed=_seed(plan.seed, 50 + j),
            actions=("walk",),
            steer=False,
            start=start,
            heading=float(np.arctan2(tangent[1], tangent[0])),
            name=f"distractor{j}",
        )
        da = random_actor(_seed(plan.seed, 60 + j), detail="low")
        dp = pose_actor(da.shape, dm, mesh=da.mesh)
        extras.append((da, dp, np.ones(dp.transforms.shape[0], dtype=bool)))
    sensors = [SensorModel.random(np.random.default_rng(_seed(plan.seed, 70 + k))) for k in range(len(rig))]
    crossings: list[Crossing] = []
    if capture:
        # their own stream, so that the rest of the scene is drawn as in a model scene
        crng = np.random.default_rng(_seed(plan.seed, 90))
        floor = [p.transforms[:, 0, :2, 3] for p in poses]
        count = int(crng.binomial(2, 0.6))
        for da, dp, cr in crossing_walkers(crng, rig, floor, fps, plan.seed, _ring_radius(env), count):
            extras.append((da, dp, cr.visible))
            crossings.append(cr)

    folder.mkdir(parents=True, exist_ok=True)
    write_calibration(rig, folder / "calibration.json")
    for c in rig.cameras:
        (folder / "frames" / c.name).mkdir(parents=True, exist_ok=True)
        (folder / "masks" / c.name).mkdir(parents=True, exist_ok=True)
        if empty_frames:
            (folder / "background" / c.name).mkdir(parents=True, exist_ok=True)
    renderer = SceneRenderer(
        rig, env, list(zip(actors, poses, strict=True)), extras, shadows="cast" if capture else "contact"
    )
    try:
        for e in range(empty_frames):
            views = renderer.render(0, e / fps, with_people=False)
            for k, (cam, (img, _)) in enumerate(zip(rig.cameras, views, strict=True)):
                noise = np.random.default_rng([plan.seed, 1_000_000 + e, k])
                bgr = apply_sensor(img, sensors[k], e / fps, noise)
                q = [int(cv2.IMWRITE_JPEG_QUALITY), sensors[k].jpeg_quality]
                _write_png(folder / "background" / cam.name / f"{e:06d}.jpg", bgr, q, ".jpg")
            if progress is not None:
                progress(1)
        for i in range(n):
            t = (empty_frames + i) / fps
            views = renderer.render(i, t)
            for k, (cam, (img, lab)) in enumerate(zip(rig.cameras, views, strict=True)):
                noise = np.random.default_rng([plan.seed, i, k])
                bgr = apply_sensor(img, sensors[k], t, noise)
                q = [int(cv2.IMWRITE_JPEG_QUALITY), sensors[k].jpeg_quality]
                _write_png(folder / "frames" / cam.name / f"{i:06d}.jpg", bgr, q, ".jpg")
                _write_png(folder / "masks" / cam.name / f"{i:06d}.png", lab)
            if progress is not None:
                progress(1)
    finally:
        renderer.close()

    gt = GroundTruth(positions={i: {j: p.joints[i] for j, p in enumerate(poses)} for i in range(n)})
    write_groundtruth(gt, folder / "groundtruth.json")
    fitted = [p.fit_errors for p in poses if p.fit_errors is not None]
    write_json(
        folder / "groundtruth_angles.json",
        {
            "about": ANGLES_ABOUT_CAPTURE if fitted else ANGLES_ABOUT,
            "pose_names": list(POSE_NAMES),
            "joint_names": list(JOINT_NAMES),
            "people": [
                {
                    "id": j,
                    "body": {
                        "shoulder_offset": [a.shape.shoulder_half_width, a.shape.shoulder_height],
                        "neck_base": a.shape.neck_base,
                        "head_center": a.shape.head_center,
                        "upper_arm_length": a.shape.upper_arm,
                        "lower_arm_length": a.shape.lower_arm,
                    },
                    **({"skeleton": p.skeleton, "fit_error_cm": _error_summary(p.fit_errors)} if fitted else {}),
                }
                for j, (a, p) in enumerate(zip(actors, poses, strict=True))
            ],
            "frames": [
                {
                    "index": i,
                    "people": [
                        {
                            "id": j,
                            "angles": p.angles[i].tolist(),
                            "root": p.roots[i].tolist(),
                            **({"fit_error_m": float(p.fit_errors[i])} if p.fit_errors is not None else {}),
                        }
                        for j, p in enumerate(poses)
                    ],
                }
                for i in range(n)
            ],
        },
    )
    doc = {
        "name": plan.name,
        "seed": plan.seed,
        "kind": kind,
        "fps": fps,
        "frames": n,
        "empty_frames": empty_frames,
        "people": [
            {
                "id": j,
                "clips": plan.clips[j] if j < len(plan.clips) else [],
                "motion": m.source,
                "skeleton": p.skeleton,
                **({"fit_error_cm": _error_summary(p.fit_errors)} if p.fit_errors is not None else {}),
                "actor": a.to_dict(),
            }
            for j, (m, a, p) in enumerate(zip(motions, actors, poses, strict=True))
        ],
        "background_people": len(extras),
        "crossings": [c.to_dict(rig) for c in crossings],
        "shadows": "cast" if capture else "contact",
        "backgrounds": env.sources,
        "train": env.train is not None,
        "sensors": [s.to_dict() for s in sensors],
        "renderer": {"pyrender": _version("pyrender"), "platform": os.environ.get("PYOPENGL_PLATFORM", "")},
        "host": platform.node(),
        "seconds_to_render": round(time.perf_counter() - started, 2),
        **(meta or {}),
    }
    write_json(folder / "synth.json", doc)
    return doc


def _error_summary(errors: FloatArray | None) -> dict[str, float] | None:
    """Mean, 90th percentile and maximum of per-frame errors (metres), in centimetres."""
    if errors is None:
        return None
    e = 100.0 * np.asarray(errors)
    return {
        "mean": round(float(e.mean()), 3),
        "p90": round(float(np.percentile(e, 90)), 3),
        "max": round(float(e.max()), 3),
    }


def _version(pkg: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(pkg)
    except PackageNotFoundError:
        return "unknown"


def write_sequences(
    options: SynthOptions,
    out: str | os.PathLike[str],
    progress: Callable[[int], None] | None = None,
    plans: list[SequencePlan] | None = None,
) -> list[Path]:
    """Plan and render every sequence of ``options`` into ``out/<name>/``.

    Each sequence is rendered into a temporary sibling folder and renamed into place when complete
    (an existing sequence of the same name is replaced); on any failure the temporary folder is
    removed, so nothing half-written is left.
    """
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {out_dir}: exists and is not a folder")
    plans = plan_sequences(options) if plans is None else plans
    rig = options.rig if options.rig is not None else default_rig(options.fps)
    rig = Rig(cameras=rig.cameras, fps=options.fps)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    meta = {"preset": options.preset if options.mocap_dir is None else f"mocap:{Path(options.mocap_dir).name}"}
    for plan in plans:
        tmp = Path(tempfile.mkdtemp(prefix=f".{plan.name}.", suffix=".tmp", dir=out_dir))
        try:
            render_sequence(
                plan,
                tmp,
                rig,
                options.data_dir,
                options.empty_frames,
                options.distractors,
                progress,
                meta,
                kind=options.scene_kind,
            )
            final = out_dir / plan.name
            old = None
            if final.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{plan.name}.", suffix=".old", dir=out_dir))
                os.replace(final, old / plan.name)
            os.replace(tmp, final)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        written.append(final)
    return written
