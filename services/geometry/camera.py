"""Calibrated cameras: pinhole projection with OpenCV distortion, rays, epipolar geometry.

Conventions used throughout posetrellis
---------------------------------------
* World frame: metres, right-handed, z up, the ground plane at z = 0.
* Camera frame: OpenCV's (x right, y down, z forward along the optical axis).
  ``X_cam = R @ X_world + t``; ``R`` and ``t`` map world to camera.
* Image coordinates: ``(u, v)`` = (column, row) in pixels, the centre of the top-left
  pixel at ``(0, 0)``, as in OpenCV. Arrays indexed as images use ``[row, col]``.
* Distortion coefficients in OpenCV's order ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_DIST_LENGTHS = (0, 4, 5, 8, 12)
_ROTATION_TOL = 1e-6


def _frozen(a: ArrayLike, shape: tuple[int, ...], what: str) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def as_points(points: ArrayLike, dim: int, what: str = "points") -> FloatArray:
    """Return ``points`` as a float64 ``(N, dim)`` array; a single point becomes ``(1, dim)``."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{what} must have shape (N, {dim}), got {arr.shape}")
    return arr


def check_rotation(R: ArrayLike, what: str = "R") -> FloatArray:
    """Validate a 3x3 rotation matrix (orthonormal, determinant +1) and return it as float64.

    Raises
    ------
    ValueError
        If ``R`` is not 3x3, not finite, not orthonormal to 1e-6, or a reflection.
    """
    arr = _frozen(R, (3, 3), what)
    err = float(np.abs(arr @ arr.T - np.eye(3)).max())
    if err > _ROTATION_TOL:
        raise ValueError(f"{what} is not a rotation matrix: |R R^T - I| = {err:.2e} (expected < {_ROTATION_TOL:g})")
    if np.linalg.det(arr) < 0:
        raise ValueError(f"{what} is a reflection (det = -1), expected a proper rotation (det = +1)")
    return arr


def distort_normalized(xy: FloatArray, dist: FloatArray) -> FloatArray:
    """Apply OpenCV lens distortion to normalised image coordinates.

    Parameters
    ----------
    xy : (N, 2) float array
        Undistorted normalised coordinates ``(X/Z, Y/Z)``.
    dist : (0|4|5|8|12,) float array
        OpenCV distortion coefficients.

    Returns
    -------
    (N, 2) float array
        Distorted normalised coordinates.
    """
    if dist.size == 0:
        return xy.copy()
    c = np.zeros(12)
    c[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    return np.stack([xd, yd], axis=1)


def undistort_normalized(xy_d: FloatArray, dist: FloatArray, iterations: int = 30) -> FloatArray:
    """Invert :func:`distort_normalized` by fixed-point iteration (OpenCV's scheme).

    Parameters
    ----------
    xy_d : (N, 2) float array
        Distorted normalised coordinates.
    dist : float array
        OpenCV distortion coefficients.
    iterations : int
        Number of fixed-point iterations; 30 reaches 1e-10 for lens distortions seen in practice.

    Returns
    -------
    (N, 2) float array
        Undistorted normalised coordinates.
    """
    if dist.size == 0:
        return xy_d.copy()
    c = np.zeros(12)
    c[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c
    xy = xy_d.copy()
    for _ in range(iterations):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        inv_radial = (1 + k4 * r2 + k5 * r4 + k6 * r6) / (1 + k1 * r2 + k2 * r4 + k3 * r6)
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
        xy = np.stack([(xy_d[:, 0] - dx) * inv_radial, (xy_d[:, 1] - dy) * inv_radial], axis=1)
    return xy


@dataclass(frozen=True)
class Camera:
    """A calibrated pinhole camera with OpenCV lens distortion.

    Parameters
    ----------
    name : str
        Camera name, unique within a rig; also the folder name of its frames.
    width, height : int
        Image size in pixels.
    K : (3, 3) float array
        Intrinsic matrix in pixels; ``fx, fy > 0``, last row ``(0, 0, 1)``.
    dist : (0|4|5|8|12,) float array
        OpenCV distortion coefficients.
    R : (3, 3) float array
        Rotation world to camera.
    t : (3,) float array, metres
        Translation world to camera (``X_cam = R X_world + t``).

    Raises
    ------
    ValueError
        On any inconsistent or invalid parameter, naming the camera and the field.
    """

    name: str
    width: int
    height: int
    K: FloatArray
    dist: FloatArray
    R: FloatArray
    t: FloatArray
    _center: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"camera {self.name!r}"
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in "/\\"):
            raise ValueError(f"camera name must be a non-empty string without slashes, got {self.name!r}")
        for attr in ("width", "height"):
            value = getattr(self, attr)
            if isinstance(value, bool) or int(value) != value or int(value) <= 0:
                raise ValueError(f"{where}: {attr} must be a positive integer, got {value!r}")
            object.__setattr__(self, attr, int(value))
        K = _frozen(self.K, (3, 3), f"{where}: K")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"{where}: K must have positive focal lengths, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
        if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
            raise ValueError(f"{where}: K must be upper triangular with last row (0, 0, 1), got {K.tolist()}")
        dist = np.array(self.dist, dtype=np.float64).ravel()
        if dist.size not in _DIST_LENGTHS:
            raise ValueError(
                f"{where}: dist must have 0, 4, 5, 8 or 12 coefficients (OpenCV order k1 k2 p1 p2 [k3 ...]), "
                f"got {dist.size}"
            )
        if not np.all(np.isfinite(dist)):
            raise ValueError(f"{where}: dist must be finite, got {dist.tolist()}")
        if dist.size and not np.any(dist):
            dist = np.zeros(0)
        dist.setflags(write=False)
        R = check_rotation(self.R, f"{where}: R")
        t = _frozen(np.ravel(np.asarray(self.t, dtype=np.float64)), (3,), f"{where}: t")
        center = -R.T @ t
        center.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "_center", center)

    # -- basic quantities -------------------------------------------------------------------
    @property
    def center(self) -> FloatArray:
        """(3,) float array, metres: the optical centre in the world frame."""
        return self._center

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def P(self) -> FloatArray:
        """(3, 4) projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def optical_axis(self) -> FloatArray:
        """(3,) unit vector: the viewing direction in the world frame."""
        return self.R[2].copy()

    def to_camera(self, points: ArrayLike) -> FloatArray:
        """World points ``(N, 3)`` to the camera frame ``(N, 3)``."""
        X = as_points(points, 3)
        # a contiguous 3x3 lets numpy use BLAS: five times faster than the transposed view for large N
        return X @ np.ascontiguousarray(self.R.T) + self.t

    def depth(self, points: ArrayLike) -> FloatArray:
        """(N,) float array, metres: the z coordinate of world points in the camera frame."""
        return self.to_camera(points)[:, 2]

    # -- projection --------------------------------------------------------------------------
    def project(self, points: ArrayLike) -> FloatArray:
        """Project world points to distorted pixel coordinates.

        Parameters
        ----------
        points : (N, 3) float array, metres, world frame

        Returns
        -------
        (N, 2) float array
            ``(u, v)`` pixels. Points behind the camera are projected all the same (as
            ``cv2.projectPoints`` does); use :meth:`depth` to tell them apart.
        """
        return self.project_with_depth(points)[0]

    def project_with_depth(self, points: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """:meth:`project` and :meth:`depth` of the same points, with one transform to the camera frame.

        Returns
        -------
        uv : (N, 2) float array, pixels
        depth : (N,) float array, metres
        """
        Xc = self.to_camera(points)
        xy = Xc[:, :2] / Xc[:, 2:3]
        return self.normalized_to_pixels(distort_normalized(xy, self.dist)), Xc[:, 2].copy()

    def normalized_to_pixels(self, xy_d: FloatArray) -> FloatArray:
        """Distorted normalised coordinates ``(N, 2)`` to pixels ``(N, 2)`` through ``K``."""
        K = self.K
        u = K[0, 0] * xy_d[:, 0] + K[0, 1] * xy_d[:, 1] + K[0, 2]
        v = K[1, 1] * xy_d[:, 1] + K[1, 2]
        return np.stack([u, v], axis=1)

    def pixels_to_normalized(self, pixels: ArrayLike) -> FloatArray:
        """Pixels ``(N, 2)`` to undistorted normalised coordinates ``(N, 2)``."""
        uv = as_points(pixels, 2, "pixels")
        K = self.K
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return undistort_normalized(np.stack([x, y], axis=1), self.dist)

    def undistort_pixels(self, pixels: ArrayLike) -> FloatArray:
        """Distorted pixels ``(N, 2)`` to the pixels an ideal pinhole with the same ``K`` would see."""
        xy = self.pixels_to_normalized(pixels)
        return self.normalized_to_pixels(xy)

    def backproject(self, pixels: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Rays through pixels.

        Parameters
        ----------
        pixels : (N, 2) float array
            Distorted pixel coordinates ``(u, v)``.

        Returns
        -------
        origins : (N, 3) float array, metres, world frame
            The optical centre, repeated.
        directions : (N, 3) float array
            Unit ray directions in the world frame, pointing away from the camera.
        """
        xy = self.pixels_to_normalized(pixels)
        d_cam = np.hstack([xy, np.ones((xy.shape[0], 1))])
        d = d_cam @ self.R  # R^T applied to each row
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.repeat(self.center[None, :], xy.shape[0], axis=0), d

    def points_at_depths(self, pixel: ArrayLike, depths: ArrayLike) -> FloatArray:
        """World points ``(M, 3)`` on the ray through one pixel at camera-frame depths ``(M,)`` (metres)."""
        xy = self.pixels_to_normalized(pixel)[0]
        z = np.asarray(depths, dtype=np.float64).ravel()
        Xc = np.stack([xy[0] * z, xy[1] * z, z], axis=1)
        return (Xc - self.t) @ self.R

    def in_image(self, pixels: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """(N,) bool: which pixels lie inside the image (pixel centres from -0.5 to size - 0.5)."""
        uv = as_points(pixels, 2, "pixels")
        return (
            (uv[:, 0] >= -0.5 - margin)
            & (uv[:, 0] <= self.width - 0.5 + margin)
            & (uv[:, 1] >= -0.5 - margin)
            & (uv[:, 1] <= self.height - 0.5 + margin)
        )

    # -- derived cameras ------------------------------------------------------------------------
    def rescaled(self, scale: float) -> Camera:
        """The same camera for an image resized by ``scale`` (as ``cv2.resize`` with ``fx = fy = scale``).

        Pixel centres stay consistent: ``u' = (u + 0.5) * scale - 0.5``.
        """
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        K = self.K.copy()
        K[0, 0] *= scale
        K[0, 1] *= scale
        K[1, 1] *= scale
        K[0, 2] = (K[0, 2] + 0.5) * scale - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * scale - 0.5
        return Camera(
            name=self.name,
            width=max(1, round(self.width * scale)),
            height=max(1, round(self.height * scale)),
            K=K,
            dist=self.dist,
            R=self.R,
            t=self.t,
        )

    def to_dict(self) -> dict[str, Any]:
        """The camera as in ``calibration.json``."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Camera:
        """Build a camera from its ``calibration.json`` entry, naming any missing field."""
        missing = [k for k in ("name", "width", "height", "K", "R", "t") if k not in d]
        if missing:
            raise ValueError(f"camera entry {d.get('name', '?')!r} is missing {', '.join(missing)}")
        try:
            return cls(
                name=d["name"],
                width=d["width"],
                height=d["height"],
                K=np.asarray(d["K"], dtype=np.float64),
                dist=np.asarray(d.get("dist", []), dtype=np.float64),
                R=np.asarray(d["R"], dtype=np.float64),
                t=np.asarray(d["t"], dtype=np.float64),
            )
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ValueError) and str(exc).startswith("camera"):
                raise
            raise ValueError(f"camera {d.get('name', '?')!r}: {exc}") from exc

    @classmethod
    def look_at(
        cls,
        name: str,
        eye: ArrayLike,
        target: ArrayLike,
        width: int,
        height: int,
        fx: float,
        fy: float | None = None,
        dist: ArrayLike = (),
        up: ArrayLike = (0.0, 0.0, 1.0),
    ) -> Camera:
        """A camera at ``eye`` (metres) looking at ``target`` with the world ``up`` appearing upwards.

        The principal point is the image centre.
        """
        eye_a = np.asarray(eye, dtype=np.float64)
        z = np.asarray(target, dtype=np.float64) - eye_a
        if np.linalg.norm(z) == 0:
            raise ValueError("look_at: eye and target coincide")
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up, dtype=np.float64))
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: viewing direction is parallel to up")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        K = np.array(
            [[fx, 0.0, (width - 1) / 2.0], [0.0, fx if fy is None else fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )
        return cls(
            name=name, width=width, height=height, K=K, dist=np.asarray(dist, dtype=np.float64), R=R, t=-R @ eye_a
        )


@dataclass(frozen=True)
class OrthographicCamera:
    """An orthographic view, as used for exemplar silhouettes.

    ``uv = scale * (R @ X)[:2] + (cx, cy)``: the camera frame follows OpenCV's axes, and
    depth (``(R @ X)[2]``) is dropped.

    Parameters
    ----------
    R : (3, 3) float array
        Rotation world (or body) to view frame.
    scale : float
        Pixels per metre.
    width, height : int
        Image size in pixels.
    cx, cy : float
        Pixel position of the origin of the projected frame.
    """

    R: FloatArray
    scale: float
    width: int
    height: int
    cx: float
    cy: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", check_rotation(self.R, "orthographic R"))
        if not np.isfinite(self.scale) or self.scale <= 0:
            raise ValueError(f"orthographic scale must be a positive number of pixels per metre, got {self.scale!r}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"orthographic image size must be positive, got {self.width}x{self.height}")

    def project(self, points: ArrayLike) -> FloatArray:
        """(N, 3) points to (N, 2) pixels."""
        X = as_points(points, 3) @ self.R.T
        return np.stack([self.scale * X[:, 0] + self.cx, self.scale * X[:, 1] + self.cy], axis=1)

    def depth(self, points: ArrayLike) -> FloatArray:
        """(N,) float: distance along the viewing direction (larger is farther)."""
        return (as_points(points, 3) @ self.R.T)[:, 2]

    @classmethod
    def from_angles(
        cls, azimuth: float, elevation: float, scale: float, width: int, height: int, cx: float, cy: float
    ) -> OrthographicCamera:
        """A view of the world origin from the direction given by ``azimuth`` and ``elevation``.

        Parameters
        ----------
        azimuth : float, radians
            Direction of the viewer, counter-clockwise about z from +x.
        elevation : float, radians
            Angle of the viewer above the horizontal plane; positive looks down.
        """
        viewer = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        z = -viewer
        x = np.cross(z, np.array([0.0, 0.0, 1.0]))
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return cls(R=np.stack([x, y, z]), scale=scale, width=width, height=height, cx=cx, cy=cy)


def orthographic_approximation(camera: Camera, point: ArrayLike, width: int, height: int) -> OrthographicCamera:
    """The orthographic view that best matches ``camera`` near a world ``point``.

    The view direction is the ray from the optical centre to ``point``, the image axes keep the
    camera's roll, and the scale is the focal length over the depth (weak perspective). The point
    projects to the centre of a ``width`` x ``height`` image.
    """
    p = as_points(point, 3)[0]
    z = p - camera.center
    dist = float(np.linalg.norm(z))
    if dist == 0 or camera.depth(p)[0] <= 0:
        raise ValueError("orthographic_approximation: point must lie in front of the camera")
    z /= dist
    x = camera.R[0] - np.dot(camera.R[0], z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    f = float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    R = np.stack([x, y, z])
    scale = f / dist
    q = R @ p
    return OrthographicCamera(
        R=R,
        scale=scale,
        width=width,
        height=height,
        cx=(width - 1) / 2.0 - scale * q[0],
        cy=(height - 1) / 2.0 - scale * q[1],
    )


def fundamental_matrix(cam_a: Camera, cam_b: Camera) -> FloatArray:
    """(3, 3) fundamental matrix with ``x_b^T F x_a = 0`` for undistorted pixels of a and b."""
    R = cam_b.R @ cam_a.R.T
    t = cam_b.t - R @ cam_a.t
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    F = np.linalg.inv(cam_b.K).T @ E @ np.linalg.inv(cam_a.K)
    return F / np.linalg.norm(F)


def epipolar_lines(cam_a: Camera, cam_b: Camera, pixels_a: ArrayLike) -> FloatArray:
    """Epipolar lines in camera b of pixels in camera a.

    Parameters
    ----------
    pixels_a : (N, 2) float array
        Distorted pixels in camera a.

    Returns
    -------
    (N, 3) float array
        Lines ``(a, b, c)`` with ``a^2 + b^2 = 1`` in camera b's *undistorted* pixel coordinates
        (see :meth:`Camera.undistort_pixels`): ``a u + b v + c`` is the signed distance in pixels.
    """
    ua = cam_a.undistort_pixels(pixels_a)
    h = np.hstack([ua, np.ones((ua.shape[0], 1))])
    lines = h @ fundamental_matrix(cam_a, cam_b).T
    return lines / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)


def triangulate(cameras: list[Camera] | tuple[Camera, ...], pixels: ArrayLike) -> FloatArray:
    """Linear (DLT) triangulation of one point seen in several cameras.

    Parameters
    ----------
    cameras : sequence of Camera, length C >= 2
    pixels : (C, 2) float array
        Distorted pixel position in each camera.

    Returns
    -------
    (3,) float array, metres, world frame
    """
    uv = as_points(pixels, 2, "pixels")
    if len(cameras) < 2 or uv.shape[0] != len(cameras):
        raise ValueError(
            f"triangulate needs one pixel per camera and at least two cameras, got {len(cameras)} and {uv.shape[0]}"
        )
    rows = []
    for cam, px in zip(cameras, uv, strict=True):
        xy = cam.pixels_to_normalized(px)[0]
        P = np.hstack([cam.R, cam.t[:, None]])
        rows.append(xy[0] * P[2] - P[0])
        rows.append(xy[1] * P[2] - P[1])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    X = vt[-1]
    return X[:3] / X[3]


@dataclass(frozen=True)
class Rig:
    """A synchronised, calibrated set of cameras.

    Parameters
    ----------
    cameras : tuple of Camera
        At least one; names unique.
    fps : float or None
        Frame rate in Hz; ``None`` where unknown (a rig file for ``synth --rig``).
    """

    cameras: tuple[Camera, ...]
    fps: float | None = None

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise ValueError("a calibration needs at least one camera")
        names = [c.name for c in cams]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"camera names must be unique, repeated: {', '.join(dupes)}")
        if self.fps is not None and (not np.isfinite(self.fps) or self.fps <= 0):
            raise ValueError(f"fps must be a positive number, got {self.fps!r}")
        object.__setattr__(self, "cameras", cams)

    @property
    def names(self) -> list[str]:
        """Camera names in rig order."""
        return [c.name for c in self.cameras]

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"no camera named {name!r}; cameras are {', '.join(self.names)}")

    def to_dict(self) -> dict[str, Any]:
        """The rig as the ``calibration.json`` document."""
        d: dict[str, Any] = {}
        if self.fps is not None:
            d["fps"] = self.fps
        d["cameras"] = [c.to_dict() for c in self.cameras]
        return d

    @classmethod
    def from_dict(cls, d: Any) -> Rig:
        """Parse a ``calibration.json`` document; raises ``ValueError`` naming what is wrong."""
        if not isinstance(d, dict) or not isinstance(d.get("cameras"), list):
            raise ValueError('calibration must be a JSON object with a "cameras" list')
        fps = d.get("fps")
        if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float))):
            raise ValueError(f"fps must be a number, got {fps!r}")
        cams = []
        for i, c in enumerate(d["cameras"]):
            if not isinstance(c, dict):
                raise ValueError(f"camera entry {i} must be an object, got {type(c).__name__}")
            cams.append(Camera.from_dict(c))
        return cls(cameras=tuple(cams), fps=None if fps is None else float(fps))
