"""Small synthetic multi-camera scenes with known answers, for the pre-processing tests and bench.

People are the 13-DOF body model rendered with :class:`ModelRenderer` at known roots into the
default rig, optionally with legs (a box from the floor to the hips, drawn as its projected
convex hull), over a textured background with sensor noise. Extras: a distractor moving in one
camera only, a low box gliding over the floor (seen by every camera, too low to be a person), a
brightness change, an empty mask in one camera (``blind``), a person leaving a camera's view.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from services.body.model import forward_kinematics
from services.geometry.camera import Camera, Rig
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from services.io.sequence import GroundTruth, write_groundtruth, write_image
from services.render.model import ModelRenderer

_RENDERER: ModelRenderer | None = None


def renderer() -> ModelRenderer:
    global _RENDERER
    if _RENDERER is None:
        _RENDERER = ModelRenderer()
    return _RENDERER


@dataclass
class Walker:
    """A person moving on a straight line from ``start`` to ``end`` (torso centre, metres) over the scene.

    ``wait = (a, b)``: the person stands at ``start`` for the first fraction ``a`` of the scene and at
    ``end`` for the last fraction ``b`` (still moving their arms), walking in between.
    """

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    color: tuple[int, int, int]
    legs: bool = True
    wave: float = 0.8
    wait: tuple[float, float] = (0.0, 0.0)

    def root(self, t: float) -> NDArray[np.float64]:
        a, b = np.array(self.start), np.array(self.end)
        t0, t1 = self.wait[0], 1.0 - self.wait[1]
        u = float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0)) if t1 > t0 else float(t >= t0)
        out: NDArray[np.float64] = a + (b - a) * u
        return out

    def pose(self, k: int) -> NDArray[np.float64]:
        p = np.zeros(13)
        p[0] = 0.6 + 0.05 * k
        p[3] = 0.35 + self.wave * (0.5 + 0.5 * np.sin(0.4 * k))
        p[4] = 0.2
        p[6] = 0.4
        p[7] = 0.3
        p[8] = 0.3 * np.sin(0.3 * k)
        p[10] = 0.3
        return p


@dataclass
class Scene:
    """Frames, true masks and truth of a synthetic scene."""

    rig: Rig
    frames: dict[str, list[NDArray[np.uint8]]]
    masks: dict[str, list[NDArray[np.bool_]]]
    backgrounds: dict[str, list[NDArray[np.uint8]]]
    roots: list[list[NDArray[np.float64]]]
    joints: list[list[NDArray[np.float64]]]
    fps: float = 20.0
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.roots)

    def read_frame(self, camera: str, index: int) -> NDArray[np.uint8]:
        return self.frames[camera][index]

    def write(self, root: Path, backgrounds: bool = True) -> Path:
        """Write the scene as a sequence folder (frames/, masks/, background/, groundtruth.json)."""
        write_calibration(self.rig, root / "calibration.json")
        for cam in self.rig.names:
            for i, img in enumerate(self.frames[cam]):
                write_image(root / "frames" / cam / f"{i:06d}.png", img)
                write_image(root / "masks" / cam / f"{i:06d}.png", self.masks[cam][i].astype(np.uint8) * 255)
            if backgrounds:
                for b, img in enumerate(self.backgrounds[cam]):
                    write_image(root / "background" / cam / f"bg{b:02d}.png", img)
        gt = GroundTruth({i: {p: j for p, j in enumerate(js)} for i, js in enumerate(self.joints)})
        write_groundtruth(gt, root / "groundtruth.json")
        return root


def textured_background(cam: Camera, seed: int) -> NDArray[np.float32]:
    """A smooth coloured texture with some sharp-edged rectangles (float, 0..255)."""
    rng = np.random.default_rng(seed)
    h, w = cam.height, cam.width
    small = rng.uniform(40, 200, size=(h // 32 + 2, w // 32 + 2, 3)).astype(np.float32)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0, 12, size=(h, w, 3)).astype(np.float32)
    img += cv2.GaussianBlur(fine, (0, 0), 1.5)
    for _ in range(12):
        x0, y0 = int(rng.integers(0, w - 40)), int(rng.integers(0, h - 40))
        x1, y1 = x0 + int(rng.integers(20, 120)), y0 + int(rng.integers(20, 120))
        img[y0:y1, x0:x1] = rng.uniform(30, 220, size=3)
    return np.clip(img, 0, 255)


def _box_corners(lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _fill_box(
    cam: Camera, lo: NDArray[np.float64], hi: NDArray[np.float64], shape: tuple[int, int]
) -> NDArray[np.bool_]:
    corners = _box_corners(lo, hi)
    # sample the box faces densely so that lens distortion bends its outline as it should
    g = np.linspace(0.0, 1.0, 7)
    pts = np.array([lo + (hi - lo) * np.array([a, b, c]) for a in g for b in g for c in g])
    pts = np.concatenate([pts, corners])
    if (cam.depth(pts) <= 0.05).any():
        return np.zeros(shape, dtype=bool)
    uv = cam.project(pts).astype(np.float32)
    hull = cv2.convexHull(uv).round().astype(np.int32)
    m = np.zeros(shape, dtype=np.uint8)
    cv2.fillConvexPoly(m, hull, 1)
    return m > 0


def make_scene(
    walkers: list[Walker],
    n_frames: int = 12,
    *,
    seed: int = 0,
    noise: float = 2.5,
    brightness: dict[int, float] | None = None,
    distractor_camera: str | None = None,
    floor_box: bool = False,
    blind: dict[str, tuple[int, int]] | None = None,
    rig: Rig | None = None,
    n_backgrounds: int = 3,
) -> Scene:
    """Render a scene.

    Parameters
    ----------
    walkers : list of Walker
    n_frames : int
    seed : int
        Seeds the textures and the noise.
    noise : float
        Standard deviation of the per-frame sensor noise (grey levels).
    brightness : dict frame -> gain, optional
        From each listed frame on, the whole image (background and people) is multiplied by the gain.
    distractor_camera : str, optional
        A camera in which a dark disc moves across the image (in no other camera).
    floor_box : bool
        A 0.4 x 0.4 x 0.35 m box gliding over the floor, seen by every camera.
    blind : dict camera -> (first, last) frames, optional
        Frames where the camera sees the empty background instead of the scene (its masks stay true).
    """
    rig = rig or default_rig()
    rng = np.random.default_rng(seed)
    r = renderer()
    bg = {cam.name: textured_background(cam, seed * 10 + k) for k, cam in enumerate(rig.cameras)}
    frames: dict[str, list[NDArray[np.uint8]]] = {c: [] for c in rig.names}
    masks: dict[str, list[NDArray[np.bool_]]] = {c: [] for c in rig.names}
    backgrounds = {
        c: [np.clip(bg[c] + rng.normal(0, noise, bg[c].shape), 0, 255).astype(np.uint8) for _ in range(n_backgrounds)]
        for c in rig.names
    }
    roots_all, joints_all = [], []
    gain = 1.0
    for k in range(n_frames):
        t = k / max(1, n_frames - 1)
        if brightness and k in brightness:
            gain = brightness[k]
        roots = [w.root(t) for w in walkers]
        poses = [w.pose(k) for w in walkers]
        roots_all.append(roots)
        joints_all.append([forward_kinematics(p, x)[0] for p, x in zip(poses, roots, strict=True)])
        box_lo = np.array([-1.5 + 2.5 * t, -1.2, 0.0])
        box_hi = box_lo + np.array([0.4, 0.4, 0.35])
        for cam in rig.cameras:
            shape = (cam.height, cam.width)
            img = bg[cam.name].copy()
            truth = np.zeros(shape, dtype=bool)
            order = np.argsort([-cam.depth(x)[0] for x in roots])
            for n in order:
                w, root = walkers[n], roots[n]
                layer = np.zeros(shape, dtype=bool)
                if w.legs:
                    lo, hi = root - np.array([0.13, 0.16, root[2]]), root + np.array([0.13, 0.16, -0.2])
                    layer |= _fill_box(cam, lo, hi, shape)
                rend = r.render(cam, poses[n], root)
                layer |= rend.silhouette
                shade = 0.75 + 0.25 * (rend.labels.astype(np.float32) % 3)[..., None]
                color = np.array(w.color, dtype=np.float32) * np.where(rend.silhouette[..., None], shade, 0.85)
                img[layer] = color[layer]
                truth |= layer
            if floor_box:
                fb = _fill_box(cam, box_lo, box_hi, shape)
                img[fb] = (60, 160, 220)
            if distractor_camera == cam.name:
                cx, cy = int(80 + 480 * t), int(120 + 200 * t)
                cv2.circle(img, (cx, cy), 45, (20, 20, 20), -1)
            if blind and cam.name in blind and blind[cam.name][0] <= k <= blind[cam.name][1]:
                img = bg[cam.name].copy()
            img = img * gain + rng.normal(0, noise, img.shape).astype(np.float32)
            frames[cam.name].append(np.clip(img, 0, 255).round().astype(np.uint8))
            masks[cam.name].append(truth)
    return Scene(rig=rig, frames=frames, masks=masks, backgrounds=backgrounds, roots=roots_all, joints=joints_all)
