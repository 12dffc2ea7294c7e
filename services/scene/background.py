"""The world around the actors: floor, backdrop walls showing real footage, a passing train, lights.

Backdrop panels stand in a ring behind the 4 x 4 m area; each shows a source: the real footage of
``backgrounds/opencv/vtest.avi`` (pedestrians crossing) or ``tree.avi`` (moving foliage), or a
street or building still (``leuvenA/B``, ``building``, ``home``, ``graf1/3``), read from the data
folder. Without the data folder (or with ``procedural=True``) every source is procedural: shop
fronts and posters, with moving pedestrian-like blobs for the animated ones. The floor is a
tiled platform with a painted safety line. On one side a train (a long textured box) may pass.
Illumination changes globally (the sun's and the ambient light's intensity drift and dip, as
clouds pass) and locally (a lamp that flickers and moves).

This module reads the footage files (that is what it is for) and otherwise computes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Image = NDArray[np.uint8]

STILLS = ("leuvenA.jpg", "leuvenB.jpg", "building.jpg", "home.jpg", "graf1.png", "graf3.png")
VIDEOS = ("vtest.avi", "tree.avi")
_TEX_WIDTH = 384


def _fit(img: Image, width: int = _TEX_WIDTH) -> Image:
    h, w = img.shape[:2]
    out: Image = np.asarray(
        cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA), dtype=np.uint8
    )
    return out


class Source:
    """An image that may change over time; :meth:`frame` gives RGB uint8 at a time in seconds."""

    animated = False
    name = "source"

    def frame(self, t: float) -> Image:
        raise NotImplementedError

    def close(self) -> None:
        """Release any open file."""


class StillSource(Source):
    def __init__(self, image_rgb: Image, name: str) -> None:
        self.image = image_rgb
        self.name = name

    def frame(self, t: float) -> Image:
        return self.image


class VideoSource(Source):
    """Frames of a video file, looping, from ``offset`` seconds, optionally cropped and mirrored.

    Reading is sequential (time only moves forward within a sequence); going back reopens the file.
    """

    animated = True

    def __init__(self, path: Path, offset: float, crop: tuple[float, float], mirror: bool) -> None:
        self.path = path
        self.name = f"{path.name}@{offset:.1f}s"
        self.offset = offset
        self.crop = crop
        self.mirror = mirror
        self._cap: cv2.VideoCapture | None = None
        self._pos = -1
        self._last: Image | None = None
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise ValueError(f"{path}: cannot be opened as a video")
        self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or 10.0
        self.count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        if self.count <= 0:
            raise ValueError(f"{path}: the video reports no frames")

    def _open(self, start: int = 0) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = cv2.VideoCapture(str(self.path))
        self._pos = -1
        if start > 0 and self._cap.set(cv2.CAP_PROP_POS_FRAMES, start):
            self._pos = int(self._cap.get(cv2.CAP_PROP_POS_FRAMES)) - 1

    def frame(self, t: float) -> Image:
        want = int(np.floor((self.offset + max(t, 0.0)) * self.fps)) % self.count
        if self._cap is None or want < self._pos:
            self._open(want)
        cap = self._cap
        while self._pos < want or self._last is None:
            if cap is None:
                raise ValueError(f"{self.path}: the video is not open")
            ok, img = cap.read()
            if not ok:
                # the file ended before the frame count it reports: start again from its first frame
                self._open()
                cap = self._cap
                want = 0
                if cap is None:
                    raise ValueError(f"{self.path}: the video is not open")
                ok, img = cap.read()
                if not ok:
                    raise ValueError(f"{self.path}: could not decode a frame")
            self._pos += 1
            if self._pos >= want:
                w = img.shape[1]
                a, b = int(self.crop[0] * w), int(self.crop[1] * w)
                img = img[:, a:b]
                if self.mirror:
                    img = img[:, ::-1]
                self._last = _fit(np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))
        return self._last

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ProceduralSource(Source):
    """Shop fronts, windows and posters; animated ones have pedestrian-like figures crossing."""

    def __init__(self, rng: np.random.Generator, animated: bool, name: str = "procedural") -> None:
        self.animated = animated
        self.name = name + ("-animated" if animated else "")
        w, h = _TEX_WIDTH, 288
        base = np.zeros((h, w, 3))
        base[:] = rng.uniform(60, 200, 3)
        for _ in range(int(rng.integers(8, 20))):
            x0, y0 = int(rng.integers(0, w - 20)), int(rng.integers(0, h - 20))
            x1, y1 = x0 + int(rng.integers(15, w // 3)), y0 + int(rng.integers(15, h // 2))
            base[y0:y1, x0:x1] = rng.uniform(0, 255, 3)
        stripes = rng.random() < 0.5
        if stripes:
            period = int(rng.integers(8, 30))
            base[:, (np.arange(w) // period) % 2 == 0] *= 0.85
        base *= 1 + 0.05 * rng.normal(size=(h, w, 1))
        self.base = np.clip(base, 0, 255).astype(np.uint8)
        n = int(rng.integers(3, 8)) if animated else 0
        self.walkers = [
            (rng.uniform(0, w), rng.uniform(-60, 60), rng.uniform(0.55, 0.95) * h, rng.uniform(0, 255, 3))
            for _ in range(n)
        ]

    def frame(self, t: float) -> Image:
        if not self.walkers:
            return self.base
        img = self.base.copy()
        w = img.shape[1]
        for x0, speed, foot, colour in self.walkers:
            x = int((x0 + speed * t) % (w + 40)) - 20
            height = int(foot * 0.45)
            cv2.ellipse(
                img, (x, int(foot - height / 2)), (max(3, height // 7), height // 2), 0, 0, 360, colour.tolist(), -1
            )
            cv2.circle(img, (x, int(foot - height - height // 8)), max(2, height // 9), (200, 160, 130), -1)
        return img


@dataclass
class Library:
    """The real backgrounds found in a data folder (``backgrounds/``), if any."""

    stills: list[Path] = field(default_factory=list)
    videos: list[Path] = field(default_factory=list)
    textures: list[Path] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not (self.stills or self.videos)


def find_backgrounds(data_dir: str | os.PathLike[str] | None) -> Library:
    """Look for the footage under ``data_dir/backgrounds`` (an empty library without it)."""
    lib = Library()
    if data_dir is None:
        return lib
    root = Path(data_dir) / "backgrounds"
    lib.stills = [p for p in (root / "opencv" / n for n in STILLS) if p.is_file()]
    lib.videos = [p for p in (root / "opencv" / n for n in VIDEOS) if p.is_file()]
    lib.textures = (
        sorted(p for p in (root / "skimage").glob("*.png") if p.is_file()) if (root / "skimage").is_dir() else []
    )
    return lib


def _read_rgb(path: Path) -> Image:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not a readable image")
    return _fit(np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))


@dataclass
class Panel:
    """A vertical textured rectangle: bottom-left corner, horizontal direction, width and height (metres)."""

    corner: FloatArray
    direction: FloatArray
    width: float
    height: float
    source: Source


@dataclass
class Train:
    """A box of ``length x width x height`` metres moving along ``direction`` past ``origin``."""

    origin: FloatArray
    direction: FloatArray
    length: float
    width: float
    height: float
    speed: float
    t_pass: float
    texture: Image

    def position(self, t: float) -> FloatArray:
        """Centre of the train's floor at time ``t``: it passes ``origin`` at ``t_pass``."""
        out: FloatArray = self.origin + self.direction * self.speed * (t - self.t_pass)
        return out


@dataclass
class Lighting:
    """Illumination over time: functions of seconds."""

    sun_direction: FloatArray
    sun: Callable[[float], float]
    ambient: Callable[[float], float]
    lamp_position: Callable[[float], FloatArray]
    lamp: Callable[[float], float]
    lamp_colour: tuple[float, float, float]


@dataclass
class Environment:
    """Everything in a scene that is not a person of interest."""

    floor: Image
    floor_tile: float
    panels: list[Panel]
    train: Train | None
    lighting: Lighting
    sources: list[str]

    def close(self) -> None:
        for p in self.panels:
            p.source.close()


def floor_texture(rng: np.random.Generator, library: Library) -> Image:
    """A platform floor: tiles (or a real ground texture, tinted) and a yellow safety line."""
    n = 512
    if library.textures and rng.random() < 0.6:
        path = library.textures[int(rng.integers(len(library.textures)))]
        g = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise ValueError(f"{path}: not a readable image")
        g = cv2.resize(g, (n, n)).astype(np.float64) / 255.0
        tint = rng.uniform(0.5, 0.8, 3)
        img = (0.35 + 0.65 * g[..., None]) * tint * 255
    else:
        base = rng.uniform(90, 170)
        img = np.ones((n, n, 3)) * base * rng.uniform(0.9, 1.1, 3)
        k = n // 4
        yy, xx = np.mgrid[0:n, 0:n]
        img[((xx % k) < 3) | ((yy % k) < 3)] *= 0.7
        img *= 1 + 0.06 * rng.normal(size=(n, n, 1))
    img[:, n // 2 - 10 : n // 2 + 10] = [210, 180, 40]
    return np.clip(img, 0, 255).astype(np.uint8)


def train_texture(rng: np.random.Generator) -> Image:
    """A train's side: body colour, a band of windows, doors."""
    w, h = 1024, 128
    body = rng.uniform(60, 230, 3)
    img = np.ones((h, w, 3)) * body
    img[int(0.78 * h) : int(0.86 * h)] = rng.uniform(0, 255, 3)
    for x in range(10, w - 30, 38):
        img[int(0.2 * h) : int(0.5 * h), x : x + 28] = np.array([40.0, 50.0, 60.0]) + rng.uniform(0, 40)
    for x in range(80, w, 256):
        img[int(0.15 * h) : int(0.95 * h), x : x + 30] *= 0.6
    return np.clip(img, 0, 255).astype(np.uint8)


def _sources(rng: np.random.Generator, library: Library, n: int) -> list[Source]:
    out: list[Source] = []
    for k in range(n):
        if library.empty:
            out.append(ProceduralSource(rng, animated=rng.random() < 0.5, name=f"procedural{k}"))
            continue
        r = rng.random()
        if library.videos and r < 0.55:
            vids = [v for v in library.videos if v.name == "vtest.avi"] or library.videos
            path = vids[0] if rng.random() < 0.8 else library.videos[int(rng.integers(len(library.videos)))]
            a = rng.uniform(0.0, 0.5)
            out.append(VideoSource(path, float(rng.uniform(0, 60)), (a, a + 0.5), bool(rng.random() < 0.5)))
        elif library.stills and r < 0.9:
            p = library.stills[int(rng.integers(len(library.stills)))]
            img = _read_rgb(p)
            if rng.random() < 0.5:
                img = np.ascontiguousarray(img[:, ::-1])
            out.append(StillSource(img, p.name))
        else:
            out.append(ProceduralSource(rng, animated=True, name=f"procedural{k}"))
    return out


def build_environment(
    rng: np.random.Generator,
    library: Library,
    duration: float,
    train_side: float | None = None,
    train: bool = True,
) -> Environment:
    """A random environment around the area.

    Parameters
    ----------
    duration : float, seconds
        Length of the sequence (the train passes within it, lights vary over it).
    train_side : float, radians, optional
        Azimuth of the side the train passes on; random by default.
    """
    radius = float(rng.uniform(6.0, 7.5))
    n_panels = 8
    side = float(rng.uniform(-np.pi, np.pi)) if train_side is None else train_side
    sources = _sources(rng, library, n_panels + 3)
    panels: list[Panel] = []
    for k in range(n_panels):
        az0 = side + np.pi / n_panels + 2 * np.pi * k / n_panels
        az1 = az0 + 2 * np.pi / n_panels
        mid = 0.5 * (az0 + az1)
        if train and abs((mid - side + np.pi) % (2 * np.pi) - np.pi) < 0.7:
            continue
        a = radius * np.array([np.cos(az0), np.sin(az0), 0.0])
        b = radius * np.array([np.cos(az1), np.sin(az1), 0.0])
        width = float(np.linalg.norm(b - a))
        panels.append(Panel(a, (b - a) / width, width, float(rng.uniform(3.0, 4.5)), sources[k]))
    normal = np.array([np.cos(side), np.sin(side), 0.0])
    tangent = np.array([-np.sin(side), np.cos(side), 0.0])
    far = 11.0
    for j in range(3):
        corner = normal * far + tangent * (-9.0 + 6.0 * j)
        panels.append(Panel(corner, tangent, 6.0, 5.0, sources[n_panels + j]))
    tr: Train | None = None
    if train:
        tr = Train(
            origin=normal * float(rng.uniform(5.0, 5.8)) + normal * 1.5,
            direction=tangent * (1.0 if rng.random() < 0.5 else -1.0),
            length=float(rng.uniform(40.0, 70.0)),
            width=3.0,
            height=float(rng.uniform(3.2, 3.8)),
            speed=float(rng.uniform(8.0, 14.0)),
            t_pass=float(rng.uniform(0.2, 0.8) * duration),
            texture=train_texture(rng),
        )
    lighting = _lighting(rng, duration)
    return Environment(
        floor=floor_texture(rng, library),
        floor_tile=float(rng.uniform(1.5, 3.0)),
        panels=panels,
        train=tr,
        lighting=lighting,
        sources=sorted({p.source.name for p in panels}),
    )


def _lighting(rng: np.random.Generator, duration: float) -> Lighting:
    el = rng.uniform(np.deg2rad(35), np.deg2rad(70))
    az = rng.uniform(-np.pi, np.pi)
    sun_dir = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    base = float(rng.uniform(2.5, 4.0))
    drift_f = rng.uniform(0.03, 0.1)
    drift_p = rng.uniform(0, 2 * np.pi)
    n_clouds = int(rng.integers(1, 4))
    clouds = [(rng.uniform(0, duration), rng.uniform(0.5, 2.5), rng.uniform(0.25, 0.6)) for _ in range(n_clouds)]

    def sun(t: float) -> float:
        v = base * (1.0 + 0.15 * np.sin(2 * np.pi * drift_f * t + drift_p))
        for c, w, depth in clouds:
            v *= 1.0 - depth * np.exp(-0.5 * ((t - c) / w) ** 2)
        return float(v)

    amb = float(rng.uniform(0.25, 0.4))

    def ambient(t: float) -> float:
        return float(amb * (0.6 + 0.4 * sun(t) / base))

    lamp_az = rng.uniform(-np.pi, np.pi)
    lamp_speed = rng.uniform(-0.4, 0.4)
    lamp_power = float(rng.uniform(8.0, 25.0))
    flicker = [(rng.uniform(0, duration), rng.uniform(0.2, 1.0)) for _ in range(int(rng.integers(0, 3)))]

    def lamp_position(t: float) -> FloatArray:
        a = lamp_az + lamp_speed * t
        return np.array([3.0 * np.cos(a), 3.0 * np.sin(a), 2.8])

    def lamp(t: float) -> float:
        on = 1.0
        for c, w in flicker:
            if c <= t < c + w:
                on = 0.15
        return lamp_power * on

    colour = (1.0, float(rng.uniform(0.8, 1.0)), float(rng.uniform(0.6, 0.95)))
    return Lighting(sun_dir, sun, ambient, lamp_position, lamp, colour)
