"""Offscreen rendering of benchmark scenes with pyrender (EGL), lens distortion, and a sensor model.

Each camera is rendered as an ideal pinhole with the camera's focal lengths and a field of view
large enough to hold every ray of the real (distorted) image; :func:`cv2.remap` then resamples it
through :meth:`Camera.pixels_to_normalized`, so the image matches :meth:`Camera.project` exactly
(distortion, principal point and skew included). Person masks are the people's meshes projected
through :meth:`Camera.project` and z-buffered by :func:`services.render.raster.rasterize`
(the triangles are a few pixels across, so their straight edges in the distorted image are exact
to well below a pixel): value ``id + 1`` for each person of interest, 0 elsewhere.

Shadows (:data:`SHADOWS`): ``"contact"`` darkens the floor softly under each person's pelvis
(the earlier scenes); ``"cast"`` casts the sun's shadow: every person's mesh (background people's
too) is projected onto the floor along the sun's direction, the projected triangles are
rasterised in each camera (the same 3D shadow in every view), and the sun's light is removed there
(the ambient and lamp light remain); its edge is softened by one pixel. The lamp's own shadow is
left to the soft contact darkening, applied then to the lamp's light only. With either, masks
count background people as occluders: a person of interest hidden behind one is not in the mask
where it hides them.

Pixel conventions: OpenCV puts pixel centres at integer ``(u, v)``, OpenGL at half-integers,
hence the principal point ``(cx + 0.5, cy + 0.5)`` given to pyrender's intrinsics camera (whose
projection matrix already accounts for OpenGL counting rows from the bottom).

The sensor model adds, per camera: vignetting, a slight defocus blur, a colour gain (white
balance and exposure drifting over time), Gaussian read noise and signal-dependent shot noise;
JPEG compression happens when the frame is written.

``PYOPENGL_PLATFORM`` is set to ``egl`` before pyrender is imported (unless already set).
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from dataclasses import dataclass

import cv2
import numpy as np
import pyrender
from numpy.typing import NDArray

from services.geometry.camera import Camera, Rig
from services.render.raster import rasterize
from services.scene.actor import Actor, ActorPose, skin
from services.scene.background import Environment, Lighting, Panel

FloatArray = NDArray[np.float64]
Image = NDArray[np.uint8]

SHADOWS = ("contact", "cast")

_MSAA_SAMPLES = 0
"""Samples of pyrender's offscreen framebuffer. pyrender hard-codes 4x multisampling, which costs
llvmpipe (Mesa's software renderer, what runs on machines without a GPU) about a third of the
rendering time; edges are softened by the sensor model's defocus blur instead."""


def _use_msaa_samples(samples: int) -> None:
    import pyrender.renderer as pr

    original = getattr(pr, "_posetrellis_original_storage", pr.glRenderbufferStorageMultisample)
    pr._posetrellis_original_storage = original

    def storage(target: int, _samples: int, fmt: int, width: int, height: int) -> None:
        original(target, samples, fmt, width, height)

    pr.glRenderbufferStorageMultisample = storage


_use_msaa_samples(_MSAA_SAMPLES)


# -- cameras ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VirtualView:
    """The undistorted pinhole rendered for one camera, and the maps back to the camera's pixels.

    Attributes
    ----------
    K : (3, 3) float array
        Intrinsics of the pinhole (OpenCV convention).
    width, height : int
        Size of the pinhole image.
    map_x, map_y : (H, W) float32 arrays
        For each pixel of the real camera, where to sample the pinhole image (``cv2.remap``).
    """

    K: FloatArray
    width: int
    height: int
    map_x: NDArray[np.float32]
    map_y: NDArray[np.float32]


def virtual_views(rig: Rig, margin: int = 3) -> list[VirtualView]:
    """Pinhole views for every camera of a rig, all of one size (the renderer keeps one framebuffer)."""
    needs = []
    for cam in rig.cameras:
        xy = camera_rays(cam)[1]
        fx, fy = cam.K[0, 0], cam.K[1, 1]
        px, py = fx * xy[:, 0], fy * xy[:, 1]
        needs.append((cam, px, py))
    W = int(np.ceil(max(p[1].max() - p[1].min() for p in needs))) + 2 * margin + 1
    H = int(np.ceil(max(p[2].max() - p[2].min() for p in needs))) + 2 * margin + 1
    out = []
    for cam, px, py in needs:
        cx = (W - 1) / 2.0 - 0.5 * (px.max() + px.min())
        cy = (H - 1) / 2.0 - 0.5 * (py.max() + py.min())
        K = np.array([[cam.K[0, 0], 0.0, cx], [0.0, cam.K[1, 1], cy], [0.0, 0.0, 1.0]])
        out.append(
            VirtualView(
                K=K,
                width=W,
                height=H,
                map_x=(px + cx).reshape(cam.height, cam.width).astype(np.float32),
                map_y=(py + cy).reshape(cam.height, cam.width).astype(np.float32),
            )
        )
    return out


def gl_camera_pose(camera: Camera) -> FloatArray:
    """pyrender camera-to-world pose (OpenGL axes: x right, y up, looking along -z)."""
    pose = np.eye(4)
    pose[:3, :3] = camera.R.T
    pose[:3, 3] = camera.center
    out: FloatArray = pose @ np.diag([1.0, -1.0, -1.0, 1.0])
    return out


def gl_intrinsics(view: VirtualView, znear: float = 0.1, zfar: float = 80.0) -> pyrender.IntrinsicsCamera:
    K = view.K
    return pyrender.IntrinsicsCamera(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5, znear=znear, zfar=zfar)


# -- meshes -----------------------------------------------------------------------------------------
def _material(texture_rgb: Image, roughness: float = 0.85) -> pyrender.MetallicRoughnessMaterial:
    tex = pyrender.Texture(source=np.ascontiguousarray(texture_rgb), source_channels="RGB")
    return pyrender.MetallicRoughnessMaterial(
        baseColorTexture=tex, metallicFactor=0.0, roughnessFactor=roughness, doubleSided=True
    )


class _ActorNode:
    def __init__(self, actor: Actor, pose: ActorPose, visible: NDArray[np.bool_] | None = None) -> None:
        self.actor = actor
        self.pose = pose
        self.visible = visible
        self.material = _material(actor.mesh.texture, 0.9)
        self.node: pyrender.Node | None = None
        self._cache: tuple[int, FloatArray, FloatArray] | None = None

    def _skinned(self, frame: int) -> tuple[FloatArray, FloatArray]:
        if self._cache is None or self._cache[0] != frame:
            v, n = skin(self.actor.mesh, self.pose.transforms[frame], capture=self.pose.skeleton == "capture")
            self._cache = (frame, v, n)
        return self._cache[1], self._cache[2]

    def vertices(self, frame: int) -> FloatArray:
        return self._skinned(frame)[0]

    def present(self, frame: int) -> bool:
        """Whether the person is in the scene in frame ``frame``."""
        if frame >= self.pose.transforms.shape[0]:
            return False
        return self.visible is None or bool(self.visible[frame])

    def mesh(self, frame: int) -> pyrender.Mesh:
        v, n = self._skinned(frame)
        prim = pyrender.Primitive(
            positions=v.astype(np.float32),
            normals=n.astype(np.float32),
            texcoord_0=self.actor.mesh.uv.astype(np.float32),
            indices=self.actor.mesh.faces.astype(np.uint32),
            material=self.material,
        )
        return pyrender.Mesh(primitives=[prim])


# -- the sensor ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SensorModel:
    """Per-camera imaging imperfections.

    Attributes
    ----------
    gain : (3,) float array
        Colour gain (white balance) of the camera.
    exposure_drift : float
        Amplitude of the slow exposure change (fraction).
    drift_freq, drift_phase : float
        Frequency (Hz) and phase of the exposure change.
    vignetting : float
        Brightness lost at the image corners (fraction).
    blur_sigma : float, pixels
    read_noise : float, grey levels (standard deviation)
    shot_noise : float
        Signal-dependent noise: standard deviation ``shot_noise * sqrt(level)``.
    jpeg_quality : int
    """

    gain: FloatArray
    exposure_drift: float
    drift_freq: float
    drift_phase: float
    vignetting: float
    blur_sigma: float
    read_noise: float
    shot_noise: float
    jpeg_quality: int

    @classmethod
    def random(cls, rng: np.random.Generator) -> SensorModel:
        return cls(
            gain=rng.uniform(0.9, 1.1, 3),
            exposure_drift=float(rng.uniform(0.03, 0.1)),
            drift_freq=float(rng.uniform(0.05, 0.2)),
            drift_phase=float(rng.uniform(0, 2 * np.pi)),
            vignetting=float(rng.uniform(0.1, 0.3)),
            blur_sigma=float(rng.uniform(0.4, 0.8)),
            read_noise=float(rng.uniform(1.5, 3.5)),
            shot_noise=float(rng.uniform(0.3, 0.6)),
            jpeg_quality=int(rng.integers(75, 92)),
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "gain": self.gain.tolist(),
            "exposure_drift": self.exposure_drift,
            "drift_freq": self.drift_freq,
            "vignetting": self.vignetting,
            "blur_sigma": self.blur_sigma,
            "read_noise": self.read_noise,
            "shot_noise": self.shot_noise,
            "jpeg_quality": self.jpeg_quality,
        }


_VIGNETTE: dict[tuple[int, int], NDArray[np.float32]] = {}


def _radius2(h: int, w: int) -> NDArray[np.float32]:
    if (h, w) not in _VIGNETTE:
        yy, xx = np.ogrid[0:h, 0:w]
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        _VIGNETTE[(h, w)] = np.clip(r2 / 2.0, 0, 1).astype(np.float32)
    return _VIGNETTE[(h, w)]


def apply_sensor(image_rgb: Image, sensor: SensorModel, t: float, rng: np.random.Generator) -> Image:
    """The camera's view of a rendered image: ``(H, W, 3)`` RGB uint8 in, BGR uint8 out (OpenCV order)."""
    h, w = image_rgb.shape[:2]
    img: NDArray[np.float32] = np.ascontiguousarray(image_rgb[..., ::-1]).astype(np.float32)
    if sensor.blur_sigma > 0:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), sensor.blur_sigma), dtype=np.float32)
    vig = 1.0 - sensor.vignetting * _radius2(h, w)
    exposure = 1.0 + sensor.exposure_drift * np.sin(2 * np.pi * sensor.drift_freq * t + sensor.drift_phase)
    img *= vig[..., None]
    img *= (sensor.gain[::-1] * exposure).astype(np.float32)
    sigma = np.sqrt(np.maximum(img, 0.0))
    sigma *= np.float32(sensor.shot_noise)
    sigma += np.float32(sensor.read_noise)
    img += rng.standard_normal(img.shape, dtype=np.float32) * sigma
    img += np.float32(0.5)
    return np.clip(img, 0, 255).astype(np.uint8)


# -- the renderer ---------------------------------------------------------------------------------------
_LIN_LUT = ((np.arange(256, dtype=np.float32) / 255.0) ** 2.2).astype(np.float32)
_SRGB_STEPS = 8192
_SRGB_LUT = (np.linspace(0.0, 1.0, _SRGB_STEPS) ** (1.0 / 2.2) * 255.0 + 0.5).astype(np.uint8)


def _to_linear(img: Image) -> NDArray[np.float32]:
    """sRGB uint8 to linear float32 (pyrender's gamma of 2.2)."""
    out: NDArray[np.float32] = _LIN_LUT[img]
    return out


def _to_srgb(lin: NDArray[np.float32]) -> Image:
    """Linear float32 to sRGB uint8."""
    q = np.clip(lin * np.float32(_SRGB_STEPS - 1), 0, _SRGB_STEPS - 1).astype(np.int32)
    out: Image = _SRGB_LUT[q]
    return out


_RAYS: dict[str, tuple[FloatArray, FloatArray]] = {}


def camera_rays(camera: Camera) -> tuple[FloatArray, FloatArray]:
    """Unit ray directions ``(H*W, 3)`` through every pixel centre and their undistorted normalised
    coordinates ``(H*W, 2)``.

    Cached per camera (inverting the distortion of every pixel takes a while).
    """
    import json

    key = json.dumps(camera.to_dict())
    if key not in _RAYS:
        vv, uu = np.mgrid[0 : camera.height, 0 : camera.width]
        xy = camera.pixels_to_normalized(np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64))
        d = np.hstack([xy, np.ones((xy.shape[0], 1))]) @ camera.R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        if len(_RAYS) > 16:
            _RAYS.clear()
        _RAYS[key] = (d, xy)
    return _RAYS[key]


_SKY_TOP = np.array([0.35, 0.45, 0.6], dtype=np.float32)
_SKY_LOW = np.array([0.75, 0.78, 0.8], dtype=np.float32)


class EnvironmentView:
    """The environment as one camera sees it, ray-cast once per camera (the camera does not move).

    Every pixel's ray (through :meth:`Camera.backproject`, so lens distortion is exact) is
    intersected with the floor, the backdrop panels and the train's track corridor. Static
    surfaces are textured once; per frame only the animated panels are resampled
    (:func:`cv2.remap`), the train's extent along its track is looked up, and the shading is
    recomputed: Lambertian, with pyrender's light model (ambient + directional sun + point lamp,
    textures and output in sRGB) so that the environment and the rendered people match.
    """

    def __init__(self, camera: Camera, env: Environment) -> None:
        h, w = camera.height, camera.width
        self.camera = camera
        d = camera_rays(camera)[0]
        o = camera.center
        depth = np.full(h * w, np.inf)
        surface = np.full(h * w, -1, dtype=np.int32)
        su = np.zeros(h * w)
        sv = np.zeros(h * w)
        normals = [np.array([0.0, 0.0, 1.0])]
        # floor
        down = d[:, 2] < -1e-9
        t = np.where(down, -o[2] / np.where(down, d[:, 2], -1.0), np.inf)
        hit = np.isfinite(t) & (t > 0)
        depth[hit] = t[hit]
        surface[hit] = 0
        P = o + d * np.where(np.isfinite(depth), depth, 0.0)[:, None]
        su[hit], sv[hit] = P[hit, 0] / env.floor_tile, P[hit, 1] / env.floor_tile
        for k, p in enumerate(env.panels):
            n = np.cross(p.direction, [0.0, 0.0, 1.0])
            denom = d @ n
            ok = np.abs(denom) > 1e-9
            tp = np.where(ok, ((p.corner - o) @ n) / np.where(ok, denom, 1.0), np.inf)
            Q = o + d * np.where(np.isfinite(tp), tp, 0.0)[:, None]
            along = (Q - p.corner) @ p.direction
            up = Q[:, 2]
            hit = ok & (tp > 0) & (tp < depth) & (along >= 0) & (along <= p.width) & (up >= 0) & (up <= p.height)
            depth[hit] = tp[hit]
            surface[hit] = k + 1
            su[hit], sv[hit] = along[hit] / p.width, up[hit] / p.height
            normals.append(n if (o - p.corner) @ n > 0 else -n)
        self.shape = (h, w)
        self.surface = surface.reshape(h, w)
        self.depth = depth.reshape(h, w)
        self.points = (o + d * np.where(np.isfinite(depth), depth, 0.0)[:, None]).reshape(h, w, 3)
        self.normals = np.asarray(normals)[np.maximum(surface, 0)].reshape(h, w, 3)
        self.su, self.sv = su.reshape(h, w), sv.reshape(h, w)
        elevation = np.clip(d[:, 2].reshape(h, w), 0.0, 1.0)[..., None]
        sky = (_SKY_LOW * (1 - elevation) + _SKY_TOP * elevation).astype(np.float32)
        self.sky = self.surface < 0
        # static albedo (linear), animated panels resampled per frame
        albedo = np.zeros((h, w, 3), dtype=np.float32)
        albedo[self.sky] = sky[self.sky]
        fl = self.surface == 0
        tex = _to_linear(env.floor)
        th, tw = tex.shape[:2]
        mx = (np.mod(self.su, 1.0) * tw).astype(np.float32)
        my = (np.mod(self.sv, 1.0) * th).astype(np.float32)
        floor = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        albedo[fl] = floor[fl]
        self.panels: list[tuple[Panel, NDArray[np.bool_], tuple[slice, slice]]] = []
        for k, p in enumerate(env.panels):
            mask = self.surface == k + 1
            if not mask.any():
                continue
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            self.panels.append((p, mask, box))
            if not p.source.animated:
                self._paint(albedo, p, mask, box, _to_linear(p.source.frame(0.0)))
        self.static_albedo = albedo
        self.points32 = self.points.astype(np.float32)
        self.normals32 = self.normals.astype(np.float32)
        l_sun = -env.lighting.sun_direction / np.linalg.norm(env.lighting.sun_direction)
        self.cos_sun = np.maximum(self.normals @ l_sun, 0.0).astype(np.float32)
        self.floor_mask = self.surface == 0
        self.train = env.train
        self.corridor: list[tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray]] = []
        if env.train is not None:
            tr = env.train
            side = np.cross([0.0, 0.0, 1.0], tr.direction)
            for sgn in (-1.0, 1.0):
                base = tr.origin + side * sgn * tr.width / 2
                denom = d @ side
                ok = np.abs(denom) > 1e-9
                tp = np.where(ok, ((base - o) @ side) / np.where(ok, denom, 1.0), np.inf)
                Q = o + d * np.where(np.isfinite(tp), tp, 0.0)[:, None]
                hit = ok & (tp > 0) & (tp < depth) & (Q[:, 2] >= 0) & (Q[:, 2] <= tr.height)
                idx = np.flatnonzero(hit)
                n = side * sgn if (o - base) @ (side * sgn) > 0 else -side * sgn
                self.corridor.append(
                    (idx, (Q[idx] - tr.origin) @ tr.direction, Q[idx, 2] / tr.height, np.tile(n, (len(idx), 1)))
                )
            self.train_tex = _to_linear(tr.texture)

    def _window(self, xy: FloatArray, radius: float) -> tuple[slice, slice] | None:
        """Pixel box of the floor disc of ``radius`` metres about ``xy``, or None if out of view."""
        a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        ring = np.stack([xy[0] + radius * np.cos(a), xy[1] + radius * np.sin(a), np.zeros_like(a)], axis=1)
        if np.any(self.camera.depth(ring) <= 0.05):
            return (slice(0, self.shape[0]), slice(0, self.shape[1]))
        uv = self.camera.project(ring)
        c0, c1 = int(max(0, np.floor(uv[:, 0].min()))), int(min(self.shape[1], np.ceil(uv[:, 0].max()) + 1))
        r0, r1 = int(max(0, np.floor(uv[:, 1].min()))), int(min(self.shape[0], np.ceil(uv[:, 1].max()) + 1))
        if c0 >= c1 or r0 >= r1:
            return None
        return (slice(r0, r1), slice(c0, c1))

    def _contact(self, shade: NDArray[np.float32], shadows: list[FloatArray]) -> None:
        """Darken ``shade`` (in place) softly on the floor about each of the points ``shadows`` (x, y)."""
        for xy in shadows:
            found = self._window(xy, 0.8)
            if found is None:
                continue
            box = found
            P = self.points32[box]
            r2 = (P[..., 0] - np.float32(xy[0])) ** 2 + (P[..., 1] - np.float32(xy[1])) ** 2
            dark = np.float32(1.0) - np.float32(0.55) * np.exp(-r2 / np.float32(2 * 0.22**2))
            shade[box] = np.where(self.floor_mask[box], shade[box] * dark, shade[box])

    def _paint(
        self,
        albedo: NDArray[np.float32],
        p: Panel,
        mask: NDArray[np.bool_],
        box: tuple[slice, slice],
        lin: NDArray[np.float32],
    ) -> None:
        ih, iw = lin.shape[:2]
        mx = (self.su[box] * (iw - 1)).astype(np.float32)
        my = ((1.0 - self.sv[box]) * (ih - 1)).astype(np.float32)
        patch = cv2.remap(lin, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        m = mask[box]
        albedo[box][m] = patch[m]

    def image(
        self,
        t: float,
        lighting: Lighting,
        shadows: list[FloatArray],
        linear_cache: dict[int, tuple[Image, NDArray[np.float32]]],
        sun_shadow: NDArray[np.float32] | None = None,
    ) -> NDArray[np.float32]:
        """Linear RGB ``(H, W, 3)`` of the environment at time ``t``.

        ``shadows`` are floor points (x, y) under people, darkened softly; ``linear_cache`` holds the
        linearised source frames of this time step (shared by the cameras), each with its frame: keyed by
        the frame's ``id``, which Python gives again to a new object once the old one is freed, so an
        entry counts only while it holds that very frame (a freed procedural frame's id, taken by
        another source's frame, once painted one camera's backdrop from the wrong source). ``sun_shadow``
        ``(H, W)`` in [0, 1] is the floor's cast shadow: the sun's light is scaled by
        ``1 - sun_shadow`` on the floor, and the soft darkening under people then dims the lamp's
        light only.
        """
        albedo = self.static_albedo.copy()
        for p, mask, box in self.panels:
            if p.source.animated:
                img = p.source.frame(t)
                entry = linear_cache.get(id(img))
                if entry is None or entry[0] is not img:
                    entry = linear_cache[id(img)] = (img, _to_linear(img))
                lin = entry[1]
                self._paint(albedo, p, mask, box, lin)
        cos_sun = self.cos_sun
        normals = self.normals32
        if self.train is not None and self.corridor:
            tr = self.train
            centre = (tr.position(t) - tr.origin) @ tr.direction
            flat_a = albedo.reshape(-1, 3)
            th, tw = self.train_tex.shape[:2]
            first = True
            for idx, s_along, h_up, n in self.corridor:
                x = s_along - (centre - tr.length / 2)
                on = (x >= 0) & (x <= tr.length)
                if not on.any():
                    continue
                if first:
                    cos_sun = cos_sun.copy()
                    normals = normals.copy()
                    first = False
                u = (np.mod(x[on] / 16.0, 1.0) * (tw - 1)).astype(int)
                v = ((1.0 - h_up[on]) * (th - 1)).astype(int)
                flat_a[idx[on]] = self.train_tex[v, u]
                normals.reshape(-1, 3)[idx[on]] = n[on]
                l_sun = -lighting.sun_direction / np.linalg.norm(lighting.sun_direction)
                cos_sun.reshape(-1)[idx[on]] = np.maximum(n[on] @ l_sun, 0.0)
        to_lamp = lighting.lamp_position(t).astype(np.float32) - self.points32
        dist2 = np.maximum(np.einsum("hwc,hwc->hw", to_lamp, to_lamp), np.float32(0.05))
        cos_lamp = np.maximum(np.einsum("hwc,hwc->hw", normals, to_lamp), 0.0) / np.sqrt(dist2)
        k = np.float32(0.96 / np.pi)
        if sun_shadow is None:
            shade = cos_sun * np.float32(k * lighting.sun(t)) + cos_lamp / dist2 * np.float32(k * lighting.lamp(t))
            self._contact(shade, shadows)
        else:
            lit = np.where(self.floor_mask, np.float32(1.0) - sun_shadow, np.float32(1.0))
            lamp = cos_lamp / dist2 * np.float32(k * lighting.lamp(t))
            self._contact(lamp, shadows)
            shade = cos_sun * np.float32(k * lighting.sun(t)) * lit + lamp
        shade += np.float32(lighting.ambient(t))
        out = albedo * shade[..., None]
        out[self.sky] = albedo[self.sky] * np.float32(0.6 + 0.4 * lighting.sun(t) / max(lighting.sun(0.0), 1e-6))
        return out


def _rasterize_meshes(
    cam: Camera, vertices: list[FloatArray], faces: list[NDArray[np.int32]], labels: list[int]
) -> NDArray[np.uint8]:
    """Meshes (world-frame vertices, faces, one label each) projected through ``cam`` and z-buffered:
    ``(H, W)`` uint8 labels, 0 where none is seen."""
    uvs, depths, all_faces, face_labels = [], [], [], []
    base = 0
    for v, f, lab in zip(vertices, faces, labels, strict=True):
        uvs.append(cam.project(v))
        depths.append(cam.depth(v))
        all_faces.append(f + base)
        face_labels.append(np.full(len(f), lab, dtype=np.uint8))
        base += len(v)
    out, _ = rasterize(
        np.vstack(uvs), np.concatenate(depths), np.vstack(all_faces), np.concatenate(face_labels), cam.width, cam.height
    )
    return out


class SceneRenderer:
    """Renders one scene (environment, people of interest, background people) from every camera of a rig.

    The environment is ray-cast per camera (:class:`EnvironmentView`); the people (and background
    people) are rendered by pyrender into the cameras' pinhole views, remapped through the lens
    distortion, and composited over it.

    Parameters
    ----------
    rig : Rig
    environment : Environment
    people : list of (Actor, ActorPose)
        People of interest: in the masks with value ``index + 1``.
    extras : list of (Actor, ActorPose) or (Actor, ActorPose, visible)
        Background people (distractors): rendered, not in the masks, hiding people of interest
        in them where they pass in front; ``visible`` (F,) bool says in which frames one is in
        the scene (all by default).
    shadows : str
        ``"contact"`` or ``"cast"`` (:data:`SHADOWS`).
    """

    def __init__(
        self,
        rig: Rig,
        environment: Environment,
        people: list[tuple[Actor, ActorPose]],
        extras: list[tuple[Actor, ActorPose]] | list[tuple[Actor, ActorPose, NDArray[np.bool_]]] | None = None,
        shadows: str = "contact",
    ) -> None:
        if shadows not in SHADOWS:
            raise ValueError(f"shadows must be one of {SHADOWS}, got {shadows!r}")
        self.shadows = shadows
        self.rig = rig
        self.env = environment
        self.views = virtual_views(rig)
        self.env_views = [EnvironmentView(c, environment) for c in rig.cameras]
        self.renderer = pyrender.OffscreenRenderer(self.views[0].width, self.views[0].height)
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.3, 0.3, 0.3])
        self.cam_nodes = [
            self.scene.add(gl_intrinsics(v), pose=gl_camera_pose(c))
            for v, c in zip(self.views, rig.cameras, strict=True)
        ]
        L = environment.lighting
        self.sun = pyrender.DirectionalLight(color=[1.0, 1.0, 1.0], intensity=L.sun(0.0))
        sun_pose = np.eye(4)
        z = -L.sun_direction / np.linalg.norm(L.sun_direction)
        x = np.cross([0.0, 0.0, 1.0], z)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
        sun_pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        self.scene.add(self.sun, pose=sun_pose)
        self.lamp = pyrender.PointLight(color=[1.0, 1.0, 1.0], intensity=L.lamp(0.0))
        self.lamp_node = self.scene.add(self.lamp, pose=np.eye(4))
        self.people = [_ActorNode(a, p) for a, p in people]
        self.extras = [_ActorNode(*e) for e in (extras or [])]

    def _update(self, frame: int, t: float, with_people: bool) -> list[FloatArray]:
        feet = []
        for an in self.people + self.extras:
            if an.node is not None:
                self.scene.remove_node(an.node)
            an.node = None
            if (with_people or an in self.extras) and an.present(frame):
                an.node = self.scene.add(an.mesh(frame))
                feet.append(an.pose.transforms[frame, 0, :2, 3])
        L = self.env.lighting
        self.sun.intensity = L.sun(t)
        a = L.ambient(t)
        self.scene.ambient_light = np.array([a, a, a])
        self.lamp.intensity = L.lamp(t)
        lp = np.eye(4)
        lp[:3, 3] = L.lamp_position(t)
        self.scene.set_pose(self.lamp_node, lp)
        return feet

    def render(self, frame: int, t: float, with_people: bool = True) -> list[tuple[Image, NDArray[np.uint8]]]:
        """Render frame ``frame`` (time ``t`` seconds) in every camera.

        Returns
        -------
        list of (image, labels), one per camera in rig order
            ``image``: ``(H, W, 3)`` RGB uint8 in the camera's (distorted) pixels;
            ``labels``: ``(H, W)`` uint8, person ``k`` as ``k + 1``, 0 elsewhere.
        """
        feet = self._update(frame, t, with_people)
        cache: dict[int, tuple[Image, NDArray[np.float32]]] = {}
        out = []
        casters = self._present(frame, with_people) if self.shadows == "cast" else []
        for cam, view, node, ev in zip(self.rig.cameras, self.views, self.cam_nodes, self.env_views, strict=True):
            sun_shadow = self._sun_shadow(frame, cam, casters) if self.shadows == "cast" else None
            background = ev.image(t, self.env.lighting, feet, cache, sun_shadow)
            lab = np.zeros((cam.height, cam.width), dtype=np.uint8)
            if feet:
                fg = self._foreground(node, view)
                rows = np.flatnonzero(fg[..., 3].any(axis=1))
                if rows.size:
                    r = slice(rows[0], rows[-1] + 1)
                    alpha = fg[r, :, 3:4].astype(np.float32) / np.float32(255.0)
                    lin = _to_linear(np.ascontiguousarray(fg[r, :, :3]))
                    background[r] = lin * alpha + background[r] * (np.float32(1.0) - alpha)
                if with_people and self.people:
                    lab = self._labels(frame, cam)
            out.append((_to_srgb(background), np.ascontiguousarray(lab)))
        return out

    def _foreground(self, node: pyrender.Node, view: VirtualView) -> Image:
        """The people as one camera sees them: ``(H, W, 4)`` RGBA, premultiplied, in the camera's pixels."""
        self.scene.main_camera_node = node
        rgba, _ = self.renderer.render(self.scene, flags=pyrender.RenderFlags.RGBA)
        out: Image = np.asarray(
            cv2.remap(rgba, view.map_x, view.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0),
            dtype=np.uint8,
        )
        return out

    def foreground(self, frame: int, camera: int) -> Image:
        """RGBA ``(H, W, 4)`` of the people (people of interest and background people) of one frame in one camera."""
        self._update(frame, 0.0, True)
        return self._foreground(self.cam_nodes[camera], self.views[camera])

    def _present(self, frame: int, with_people: bool) -> list[_ActorNode]:
        """The people in frame ``frame``: people of interest (unless ``with_people`` is false), then the others."""
        return [an for an in (self.people if with_people else []) + self.extras if an.present(frame)]

    def _sun_shadow(self, frame: int, cam: Camera, casters: list[_ActorNode]) -> NDArray[np.float32]:
        """The floor's cast shadow in one camera, ``(H, W)`` float32 in [0, 1]: the casters' meshes
        projected onto the floor along the sun's direction, rasterised through the camera, edges
        softened by one pixel."""
        d = self.env.lighting.sun_direction / np.linalg.norm(self.env.lighting.sun_direction)
        if not casters or d[2] > -1e-6:
            return np.zeros((cam.height, cam.width), dtype=np.float32)
        floor = []
        for an in casters:
            v = an.vertices(frame)
            floor.append(v - (v[:, 2] / d[2])[:, None] * d[None, :])
        mask = _rasterize_meshes(cam, floor, [an.actor.mesh.faces for an in casters], [1] * len(casters))
        out: NDArray[np.float32] = np.asarray(cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.0), dtype=np.float32)
        return out

    def _labels(self, frame: int, cam: Camera) -> NDArray[np.uint8]:
        """Person labels: the people's meshes projected through the camera (with its distortion) and
        z-buffered by the numba rasteriser; triangles are a few pixels, so straight edges in the
        distorted image are exact to well below a pixel. Background people are drawn as label 0, so
        they hide whoever is behind them."""
        people = [(k + 1, an) for k, an in enumerate(self.people) if an.present(frame)]
        if not people:
            return np.zeros((cam.height, cam.width), dtype=np.uint8)
        drawn = people + [(0, an) for an in self.extras if an.present(frame)]
        return _rasterize_meshes(
            cam,
            [an.vertices(frame) for _, an in drawn],
            [an.actor.mesh.faces for _, an in drawn],
            [k for k, _ in drawn],
        )

    def close(self) -> None:
        self.renderer.delete()
        self.env.close()
