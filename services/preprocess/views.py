"""Per view: region of interest, matching scale, improved mask (voxels projected back) and edges."""

from __future__ import annotations

import math
from collections.abc import Mapping

import cv2
import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Camera, Rig
from services.preprocess.config import PreprocessConfig
from services.preprocess.grid import VoxelGrid, pixels_per_metre
from services.preprocess.people import Person
from services.preprocess.results import PersonView

BoolImage = NDArray[np.bool_]

_MIN_DEPTH = 0.05


def _disc(d: int) -> NDArray[np.uint8]:
    return np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d)), dtype=np.uint8)


def _odd(x: float) -> int:
    n = max(1, round(x))
    return n if n % 2 else n + 1


def splat(uv: NDArray[np.float64], radius: float, box: tuple[int, int, int, int], fill: float = 0.0) -> BoolImage:
    """Draw points as discs of ``radius`` pixels into the box ``(u0, v0, w, h)`` of an image.

    Parameters
    ----------
    uv : (N, 2) float array, pixels of the full image
    radius : float, pixels
    box : (u0, v0, w, h)
    fill : float, pixels
        Then close gaps up to this wide (a closing with a disc of that diameter), which fills the
        space between the projected centres of neighbouring voxels without growing the outline.

    Returns
    -------
    (h, w) bool array
    """
    u0, v0, w, h = box
    out = np.zeros((h, w), dtype=np.uint8)
    if w == 0 or h == 0 or len(uv) == 0:
        return out.astype(bool)
    col = np.rint(uv[:, 0]).astype(np.int64) - u0
    row = np.rint(uv[:, 1]).astype(np.int64) - v0
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out[row[ok], col[ok]] = 1
    d = _odd(2 * radius)
    if d > 1:
        out = np.asarray(cv2.dilate(out, _disc(d)), dtype=np.uint8)
    f = _odd(fill)
    if f > 1:
        closed = cv2.morphologyEx(out, cv2.MORPH_CLOSE, _disc(f), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out = np.asarray(closed, dtype=np.uint8)
    result: BoolImage = out > 0
    return result


def surface_voxels(ijk: NDArray[np.intp]) -> NDArray[np.intp]:
    """The voxels of a set with at least one of their 6 neighbours outside it (they alone shape its projection)."""
    if len(ijk) == 0:
        return ijk
    origin = ijk.min(axis=0) - 1
    local = ijk - origin
    sub = np.zeros(tuple(local.max(axis=0) + 2), dtype=bool)
    sub[local[:, 0], local[:, 1], local[:, 2]] = True
    inner = sub[1:-1, 1:-1, 1:-1]
    interior = (
        inner
        & sub[:-2, 1:-1, 1:-1]
        & sub[2:, 1:-1, 1:-1]
        & sub[1:-1, :-2, 1:-1]
        & sub[1:-1, 2:, 1:-1]
        & sub[1:-1, 1:-1, :-2]
        & sub[1:-1, 1:-1, 2:]
    )
    keep = ~interior[local[:, 0] - 1, local[:, 1] - 1, local[:, 2] - 1]
    out: NDArray[np.intp] = ijk[keep]
    return out


def mask_bounds(mask: BoolImage) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The bounding box of a mask's pixels.

    Parameters
    ----------
    mask : (H, W) bool array

    Returns
    -------
    (lo, hi) : two (2,) float arrays, pixels ``(u, v)`` (column, row), or None for an empty mask
        The first and the last column and row holding a mask pixel (inclusive).
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be a 2-D image, got shape {m.shape}")
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(m.any(axis=0))
    return np.array([cols[0], rows[0]], dtype=np.float64), np.array([cols[-1], rows[-1]], dtype=np.float64)


def grown_box(
    lo: NDArray[np.float64], hi: NDArray[np.float64], margin: float, width: int, height: int
) -> tuple[int, int, int, int]:
    """A region of interest: the box ``lo .. hi`` grown by ``margin`` times its size on every side, clipped.

    Parameters
    ----------
    lo, hi : (2,) float array, pixels ``(u, v)``
        Corners of the box (inclusive; ``hi`` may lie left of or above ``lo``, which gives an empty box).
    margin : float
        Growth on each side, as a fraction of the box's width (left and right) and height (top and bottom).
    width, height : int, pixels
        The image the box is clipped to.

    Returns
    -------
    (u0, v0, w, h) : ints, pixels
        The first column and row and the size; ``w == h == 0`` when nothing of it lies in the image.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    m = margin * (hi - lo)
    u_lo, v_lo = lo - m
    u_hi, v_hi = hi + m
    a = max(0, math.floor(u_lo))
    b = max(0, math.floor(v_lo))
    c = min(width, math.ceil(u_hi) + 1)
    d = min(height, math.ceil(v_hi) + 1)
    if c <= a or d <= b:
        return (min(a, width), min(b, height), 0, 0)
    return (a, b, c - a, d - b)


def mask_roi(mask: BoolImage, margin: float) -> tuple[int, int, int, int]:
    """The region of interest of a full-image mask: its bounding box grown by ``margin`` (:func:`grown_box`).

    Parameters
    ----------
    mask : (H, W) bool array
    margin : float
        As for :func:`grown_box`.

    Returns
    -------
    (u0, v0, w, h) : ints, pixels; ``(0, 0, 0, 0)`` for an empty mask
    """
    bounds = mask_bounds(mask)
    if bounds is None:
        return (0, 0, 0, 0)
    h, w = np.shape(mask)
    return grown_box(bounds[0], bounds[1], margin, w, h)


def person_view(
    person: Person,
    grid: VoxelGrid,
    camera: Camera,
    frame: NDArray[np.uint8],
    foreground: BoolImage | None,
    config: PreprocessConfig,
    centers: NDArray[np.float64] | None = None,
) -> PersonView:
    """One person in one camera.

    Parameters
    ----------
    person : Person
    grid : VoxelGrid
    camera : Camera
    frame : (H, W, 3) uint8 array
        The camera's full image (BGR).
    foreground : (H, W) bool array or None
        The camera's raw mask at full size, to refine the projected voxels with (None: the camera
        did not take part in the carving, the projected voxels alone are the mask).
    config : PreprocessConfig
    centers : (M, 3) float array, optional
        World centres of the voxels to project (default: the person's surface voxels).

    Notes
    -----
    The person's surface voxels are projected through the camera (with its distortion) and drawn
    as discs of ``mask_splat`` times half the voxel's projected size at the person's position, and
    gaps up to a projected voxel diagonal are closed. The
    ROI is their bounding box grown by ``roi_margin`` and clipped to the image. ``visible`` counts
    the surface voxels inside the image.
    """
    det = person.detection
    if centers is None:
        centers = grid.centers(surface_voxels(person.voxels))
    uv = camera.project(centers)
    inside = (camera.depth(centers) > _MIN_DEPTH) & camera.in_image(uv)
    fraction = float(inside.mean()) if len(inside) else 0.0
    visible = fraction >= config.min_visible_fraction and fraction > 0
    ppm = pixels_per_metre(camera, det.position) if camera.depth(det.position)[0] > _MIN_DEPTH else 0.0
    radius = 0.5 * config.mask_splat * grid.voxel_size * ppm
    if inside.any():
        pts = uv[inside]
        lo = pts.min(axis=0) - radius
        hi = pts.max(axis=0) + radius
    else:
        corners = np.array(
            [
                [x, y, z]
                for x in (det.lower[0], det.upper[0])
                for y in (det.lower[1], det.upper[1])
                for z in (det.lower[2], det.upper[2])
            ]
        )
        front = camera.depth(corners) > _MIN_DEPTH
        if front.any():
            c_uv = camera.project(corners[front])
            lo, hi = c_uv.min(axis=0), c_uv.max(axis=0)
        else:
            lo = hi = np.array([-1.0, -1.0])
    size = hi - lo
    if config.scale_mode == "pixels_per_metre":
        scale = config.target_pixels_per_metre / ppm if ppm > 0 else 1.0
    else:
        scale = config.target_height_px / float(size[1]) if size[1] > 0 else 1.0
    box = grown_box(lo, hi, config.roi_margin, camera.width, camera.height)
    u0, v0, w, h = box
    voxel_px = grid.voxel_size * ppm
    if inside.any():
        mask = splat(uv[inside], radius, box, fill=np.sqrt(3.0) * voxel_px + 1.0)
    else:
        mask = np.zeros((h, w), dtype=bool)
    if foreground is not None and config.refine_with_foreground and w and h:
        fg = foreground[v0 : v0 + h, u0 : u0 + w].astype(np.uint8)
        if config.refine_dilate_px > 0:
            fg = np.asarray(cv2.dilate(fg, _disc(2 * config.refine_dilate_px + 1)), dtype=np.uint8)
        mask &= fg > 0
    edges = roi_edges(frame, box, mask, config)
    return PersonView(
        person=det.id, camera=camera.name, bbox=box, scale=float(scale), mask=mask, edges=edges, visible=bool(visible)
    )


def roi_edges(
    frame: NDArray[np.uint8], box: tuple[int, int, int, int], mask: BoolImage, config: PreprocessConfig
) -> BoolImage:
    """Canny edges of the grey ROI, kept within ``edge_band_px`` of ``mask``.

    Returns
    -------
    (h, w) bool array
    """
    u0, v0, w, h = box
    if w == 0 or h == 0:
        return np.zeros((h, w), dtype=bool)
    crop = np.ascontiguousarray(frame[v0 : v0 + h, u0 : u0 + w])
    grey = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY) if crop.ndim == 3 else crop
    if config.canny_blur_sigma > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), config.canny_blur_sigma)
    e = cv2.Canny(grey, config.canny_low, config.canny_high, L2gradient=True) > 0
    band = mask.astype(np.uint8)
    if config.edge_band_px > 0:
        band = np.asarray(cv2.dilate(band, _disc(2 * config.edge_band_px + 1)), dtype=np.uint8)
    out: BoolImage = e & (band > 0)
    return out


def frame_views(
    people: list[Person],
    grid: VoxelGrid,
    rig: Rig,
    frames: Mapping[str, NDArray[np.uint8]],
    foreground: Mapping[str, BoolImage],
    used: set[str],
    config: PreprocessConfig,
) -> list[PersonView]:
    """Every person in every camera: person-major, cameras in rig order.

    ``foreground`` holds the full-size raw masks; those of cameras not in ``used`` are not used to
    refine the projected voxels.
    """
    out = []
    for person in people:
        centers = grid.centers(surface_voxels(person.voxels))
        for cam in rig.cameras:
            fg = foreground.get(cam.name) if cam.name in used else None
            out.append(person_view(person, grid, cam, frames[cam.name], fg, config, centers))
    return out
