"""Single-view matching: a view's edges brought to exemplar scale and orientation, then the tree.

The canvas
----------
Exemplars are orthographic views with a horizontal image x axis. A real camera sees the person
at its root estimate ``X`` along the ray from its centre; near ``X`` the camera is well
approximated by an orthographic view along that ray (weak perspective). The affine map from image
pixels to canvas pixels is ``x = A (u - u_X) + c``, where ``u_X`` is ``X``'s projection, ``c`` the
window centre, and ``A = s G^-1``: ``G`` holds the image displacements (pixels per metre, lens
distortion included) along the exemplar frame's axes at ``X``, and ``s`` the library's pixels per
metre. So the canvas undoes the camera's scale, roll and local distortion. With
``scale_source="preprocess"`` (the default) ``A`` is then rescaled so that its overall scale is the
pre-processing's ``PersonView.scale`` times ``library.pixels_per_metre /
preprocess_pixels_per_metre`` (pre-processing resizes the image to ``target_pixels_per_metre``
pixels per metre at the person; the exemplars are at ``library.pixels_per_metre``).

Edge pixels are mapped point by point (no image resampling), then distance-transformed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Camera
from services.hypotheses.chamfer import distance_transform
from services.hypotheses.library import ElevationSet, Library
from services.hypotheses.tree import TreeMatch, match_brute_force, match_tree, reach

FloatArray = NDArray[np.float64]

_JACOBIAN_STEP_M = 0.05


def viewer_angles(camera: Camera, point: FloatArray) -> tuple[float, float]:
    """Azimuth and elevation (radians) of the camera as seen from a world point.

    Azimuth is counter-clockwise about z from +x; elevation is positive when the camera is above
    the point (looking down at it).
    """
    d = camera.center - np.asarray(point, dtype=np.float64).reshape(3)
    return math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))


def exemplar_axes(camera: Camera, point: FloatArray) -> FloatArray:
    """(3, 3) rows x, y, z of the exemplar-like frame at ``point``: z along the ray, x horizontal."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    z = p - camera.center
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("the camera looks straight down at the person; exemplar views need a horizontal axis")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def image_to_exemplar(camera: Camera, point: FloatArray, pixels_per_metre: float) -> FloatArray:
    """``A`` (2, 2): image pixel displacements near ``point``'s projection to exemplar pixels."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    if camera.depth(p)[0] <= 0.1:
        raise ValueError("the person's root estimate is behind or at the camera")
    axes = exemplar_axes(camera, p)
    h = _JACOBIAN_STEP_M
    q = camera.project(np.stack([p + h * axes[0], p - h * axes[0], p + h * axes[1], p - h * axes[1]]))
    G = np.stack([(q[0] - q[1]) / (2 * h), (q[2] - q[3]) / (2 * h)], axis=1)
    out: FloatArray = pixels_per_metre * np.linalg.inv(G)
    return out


@dataclass(frozen=True, eq=False)
class Canvas:
    """One view of one person at exemplar scale.

    Attributes
    ----------
    dt : (H, W) float32
        Distance transform of the mapped edges (pixels).
    A : (2, 2) float
        Image-to-canvas linear map.
    u0 : (2,) float
        Image pixel of the root estimate.
    centre : (x, y) ints
        Canvas position of the root estimate (the search window's centre).
    radius : (rx, ry) ints
        Half size of the first level's position grid, pixels (horizontal, vertical).
    elevation_set : int
    azimuth, elevation : float, radians
        Viewer angles at the root estimate (:func:`viewer_angles`).
    n_edges : int
        Edge pixels that fell on the canvas.
    """

    dt: NDArray[np.float32]
    A: FloatArray
    u0: FloatArray
    centre: tuple[int, int]
    radius: tuple[int, int]
    elevation_set: int
    azimuth: float
    elevation: float
    n_edges: int

    def to_canvas(self, uv: FloatArray) -> FloatArray:
        """Image pixels ``(n, 2)`` to canvas pixels ``(n, 2)``."""
        out: FloatArray = (np.asarray(uv, dtype=np.float64) - self.u0) @ self.A.T + np.asarray(self.centre, float)
        return out

    def to_image(self, xy: FloatArray) -> FloatArray:
        """Canvas pixels ``(n, 2)`` to image pixels ``(n, 2)``."""
        out: FloatArray = (np.asarray(xy, dtype=np.float64) - np.asarray(self.centre, float)) @ np.linalg.inv(
            self.A
        ).T + self.u0
        return out


def make_canvas(
    edge_uv: FloatArray,
    camera: Camera,
    root: FloatArray,
    library: Library,
    radius_m: float | tuple[float, float],
    scale: float | None = None,
    elevation_set: ElevationSet | None = None,
) -> Canvas:
    """Map a view's edge pixels to a canvas for matching.

    Parameters
    ----------
    edge_uv : (K, 2) float array
        Edge pixels ``(u, v)`` in the full image.
    camera : Camera
    root : (3,) float array, metres, world frame
        Root (torso centre) estimate.
    library : Library
    radius_m : float or (horizontal, vertical)
        Half size of the search window of torso-centre positions at the person, metres.
    scale : float, optional
        Overall image-to-canvas scale to impose (see the module docstring); None keeps the
        calibration's.
    elevation_set : ElevationSet, optional
        Default: the set nearest to the viewer's elevation.
    """
    X = np.asarray(root, dtype=np.float64).reshape(3)
    az, el = viewer_angles(camera, X)
    eset = elevation_set if elevation_set is not None else library.nearest_set(el)[0]
    A = image_to_exemplar(camera, X, library.pixels_per_metre)
    if scale is not None:
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        A = A * (scale / math.sqrt(abs(np.linalg.det(A))))
    params = library.params
    rm = radius_m if isinstance(radius_m, tuple) else (radius_m, radius_m)
    radius = (max(0, round(rm[0] * params.pixels_per_metre)), max(0, round(rm[1] * params.pixels_per_metre)))
    sx, sy = reach(radius[0], params.level_steps_px), reach(radius[1], params.level_steps_px)
    view = eset.view
    width, height = view.width + 2 * sx, view.height + 2 * sy
    centre = (view.cx + sx, view.cy + sy)
    u0 = camera.project(X)[0]
    canvas = Canvas(
        dt=np.zeros((1, 1), np.float32),
        A=A,
        u0=u0,
        centre=centre,
        radius=radius,
        elevation_set=eset.index,
        azimuth=az,
        elevation=el,
        n_edges=0,
    )
    img = np.zeros((height, width), dtype=bool)
    pts = np.asarray(edge_uv, dtype=np.float64).reshape(-1, 2)
    n_edges = 0
    if len(pts):
        xy = np.rint(canvas.to_canvas(pts)).astype(np.int64)
        ok = (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
        img[xy[ok, 1], xy[ok, 0]] = True
        n_edges = int(ok.sum())
    return replace(canvas, dt=distance_transform(img), n_edges=n_edges)


def match_canvas(
    canvas: Canvas,
    library: Library,
    n_best: int,
    threshold_scale: float = 1.0,
    max_frontier: int = 20000,
    positions_per_node: int = 1,
) -> TreeMatch:
    """Traverse the canvas's elevation set's tree (:func:`services.hypotheses.tree.match_tree`)."""
    eset = library.sets[canvas.elevation_set]
    thr = np.asarray(eset.thresholds, dtype=np.float64) * threshold_scale
    p = library.params
    return match_tree(
        canvas.dt,
        canvas.centre,
        canvas.radius,
        eset.level_ptr,
        eset.node_tpl,
        eset.child_ptr,
        eset.children,
        eset.tpl_ptr,
        eset.tpl_pts,
        thr,
        p.level_steps_px,
        p.tau_px,
        n_best,
        max_frontier,
        positions_per_node,
    )


def match_canvas_brute_force(canvas: Canvas, library: Library, n_best: int) -> TreeMatch:
    """Every exemplar of the canvas's elevation set at every position the tree can reach (the reference)."""
    eset = library.sets[canvas.elevation_set]
    p = library.params
    half = (reach(canvas.radius[0], p.level_steps_px), reach(canvas.radius[1], p.level_steps_px))
    return match_brute_force(canvas.dt, canvas.centre, half, eset.tpl_ptr, eset.tpl_pts, p.tau_px, n_best)
