"""The voxel grid over the cameras' common floor area, and where its voxels fall in each image.

Voxels are indexed ``(i, j, k)`` along world ``(x, y, z)``; flat arrays over the grid use C order
of the shape ``(nx, ny, nz)`` (z fastest). Voxel ``(i, j, k)`` spans
``origin + voxel_size * [(i, j, k), (i + 1, j + 1, k + 1)]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from services.geometry.camera import Camera, Rig
from services.preprocess.config import PreprocessConfig

FloatArray = NDArray[np.float64]

MAX_CAMERAS = 16
"""Camera votes are bits of a uint16."""

_MIN_DEPTH = 0.05


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """A regular grid of cubic voxels.

    Attributes
    ----------
    origin : (3,) float array, metres
        Lower corner of voxel ``(0, 0, 0)``.
    voxel_size : float, metres
    shape : (nx, ny, nz)
    """

    origin: FloatArray
    voxel_size: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        o = np.array(self.origin, dtype=np.float64).reshape(3)
        o.setflags(write=False)
        object.__setattr__(self, "origin", o)
        if not (self.voxel_size > 0 and all(int(n) >= 1 for n in self.shape)):
            raise ValueError(f"a voxel grid needs a positive voxel size and shape, got {self.voxel_size}, {self.shape}")
        object.__setattr__(self, "shape", tuple(int(n) for n in self.shape))

    @property
    def size(self) -> int:
        """Number of voxels."""
        return int(np.prod(self.shape))

    @property
    def upper(self) -> FloatArray:
        """(3,) float array, metres: the upper corner of the grid."""
        out: FloatArray = self.origin + self.voxel_size * np.array(self.shape)
        return out

    def centers(self, ijk: NDArray[np.integer] | None = None) -> FloatArray:
        """World centres ``(N, 3)`` of the voxels with indices ``ijk`` ``(N, 3)``, or of all voxels in flat order."""
        if ijk is None:
            ijk = np.indices(self.shape).reshape(3, -1).T
        out: FloatArray = self.origin + (np.asarray(ijk, dtype=np.float64) + 0.5) * self.voxel_size
        return out

    @classmethod
    def from_bounds(cls, bounds: tuple[float, float, float, float, float, float], voxel_size: float) -> VoxelGrid:
        """The grid of ``voxel_size`` cubes covering ``(xmin, xmax, ymin, ymax, zmin, zmax)``, grown to whole voxels."""
        lo = np.array(bounds[0::2], dtype=np.float64)
        hi = np.array(bounds[1::2], dtype=np.float64)
        n = np.maximum(1, np.ceil((hi - lo) / voxel_size - 1e-9).astype(int))
        return cls(origin=lo, voxel_size=voxel_size, shape=(int(n[0]), int(n[1]), int(n[2])))


def _seen(camera: Camera, points: FloatArray) -> NDArray[np.bool_]:
    uv, depth = camera.project_with_depth(points)
    out: NDArray[np.bool_] = (depth > _MIN_DEPTH) & camera.in_image(uv)
    return out


def auto_bounds(rig: Rig, config: PreprocessConfig) -> tuple[float, float, float, float, float, float]:
    """The cameras' common floor area, times the configured height range.

    Floor positions ``(x, y)`` are sampled every ``coverage_step_m`` over the bounding box of the
    camera centres (grown by the largest centre-to-centre distance); a position belongs to the
    area when the points ``coverage_heights_m`` above it are all seen (in front of the camera and
    inside its image) by ``coverage_min_views`` cameras (default all): by default, where a standing
    person would be seen from the hips to the top of the head. The result is the bounding box of
    those positions grown by ``coverage_margin_m``. A grid reaching beyond the area where people
    are expected only adds places for phantoms (cones of clutter near one camera crossing those
    of distant clutter in the others).

    Returns
    -------
    (xmin, xmax, ymin, ymax, zmin, zmax) : floats, metres

    Raises
    ------
    ValueError
        When no floor position is seen by enough cameras.
    """
    need = len(rig) if config.coverage_min_views is None else config.coverage_min_views
    if need > len(rig):
        raise ValueError(f"coverage_min_views is {need} but the rig has only {len(rig)} cameras")
    centers = np.array([c.center for c in rig.cameras])
    spread = float(np.ptp(centers[:, :2], axis=0).max()) if len(rig) > 1 else 5.0
    lo = centers[:, :2].min(axis=0) - spread
    hi = centers[:, :2].max(axis=0) + spread
    step = config.coverage_step_m
    xs = np.arange(lo[0], hi[0] + step / 2, step)
    ys = np.arange(lo[1], hi[1] + step / 2, step)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ok = np.ones(X.size, dtype=bool)
    for height in config.coverage_heights_m:
        pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, height)], axis=1)
        count = np.zeros(len(pts), dtype=int)
        for cam in rig.cameras:
            count += _seen(cam, pts)
        ok &= count >= need
    covered = np.stack([X.ravel(), Y.ravel()], axis=1)[ok]
    if covered.size == 0:
        heights = ", ".join(f"{h:g}" for h in config.coverage_heights_m)
        raise ValueError(
            f"no floor position is seen by {need} cameras at heights {heights} m: "
            "the cameras share no field of view; give PreprocessConfig.grid_bounds"
        )
    m = config.coverage_margin_m + step / 2
    x0, y0 = covered.min(axis=0) - m
    x1, y1 = covered.max(axis=0) + m
    z0, z1 = config.grid_z_range_m
    return (float(x0), float(x1), float(y0), float(y1), float(z0), float(z1))


def make_grid(rig: Rig, config: PreprocessConfig) -> VoxelGrid:
    """The voxel grid of ``config`` (its ``grid_bounds``, or :func:`auto_bounds`)."""
    bounds = config.grid_bounds if config.grid_bounds is not None else auto_bounds(rig, config)
    return VoxelGrid.from_bounds(bounds, config.voxel_size_m)


def mask_shape(camera: Camera, scale: float) -> tuple[int, int]:
    """``(rows, cols)`` of a camera's image resized by ``scale`` (as ``cv2.resize`` rounds)."""
    return (max(1, round(camera.height * scale)), max(1, round(camera.width * scale)))


@dataclass(frozen=True, eq=False)
class VoxelLookup:
    """Where each voxel centre falls in each camera's mask at processing resolution.

    Attributes
    ----------
    grid : VoxelGrid
    cameras : tuple of str
        Camera names in rig order; camera ``c`` is vote bit ``1 << c``.
    pixel : (C, N) int32 array
        Index of the voxel's pixel in the concatenation of the flattened masks (camera ``c``'s mask
        starts at ``offsets[c]``), or -1 where the voxel is behind the camera or outside its image.
    offsets : (C + 1,) int64 array
        Start of each camera's mask in the concatenation, and the total length.
    shapes : tuple of (rows, cols)
        Mask shape of each camera.
    seen : (N,) uint16 array
        Bit ``c`` set where camera ``c`` sees the voxel.
    block : int
        Edge of the cubic blocks of voxels that carving tests first (coarse to fine).
    block_rects : (C, B, 4) int32 array
        Per camera and block: ``(row0, col0, row1, col1)``, inclusive, the bounding rectangle of the
        pixels of the block's voxels in the camera's mask (row0 > row1 where the camera sees none).
    block_seen : (B,) uint16 array
        Bit ``c`` set where camera ``c`` sees every voxel of the block.
    """

    grid: VoxelGrid
    cameras: tuple[str, ...]
    pixel: NDArray[np.int32]
    offsets: NDArray[np.int64]
    shapes: tuple[tuple[int, int], ...]
    seen: NDArray[np.uint16]
    block: int
    block_rects: NDArray[np.int32]
    block_seen: NDArray[np.uint16]

    @property
    def n_cameras(self) -> int:
        return len(self.cameras)

    @property
    def block_shape(self) -> tuple[int, int, int]:
        """Number of blocks along x, y, z (the last ones may be partial)."""
        b = self.block
        nx, ny, nz = self.grid.shape
        return (-(-nx // b), -(-ny // b), -(-nz // b))


@numba.njit(cache=True)
def _block_rects(
    pixel: NDArray[np.int32],
    offsets: NDArray[np.int64],
    widths: NDArray[np.int64],
    shape: tuple[int, int, int],
    b: int,
    rects: NDArray[np.int32],
    all_seen: NDArray[np.uint16],
) -> None:
    nx, ny, nz = shape
    bx, by, bz = -(-nx // b), -(-ny // b), -(-nz // b)
    n_cam = pixel.shape[0]
    for bi in range(bx):
        for bj in range(by):
            for bk in range(bz):
                blk = (bi * by + bj) * bz + bk
                bits = (1 << n_cam) - 1
                for c in range(n_cam):
                    rects[c, blk, 0] = 1 << 30
                    rects[c, blk, 1] = 1 << 30
                    rects[c, blk, 2] = -1
                    rects[c, blk, 3] = -1
                for i in range(bi * b, min(nx, bi * b + b)):
                    for j in range(bj * b, min(ny, bj * b + b)):
                        base = (i * ny + j) * nz
                        for k in range(bk * b, min(nz, bk * b + b)):
                            for c in range(n_cam):
                                p = pixel[c, base + k]
                                if p < 0:
                                    bits &= ~(1 << c)
                                    continue
                                q = p - offsets[c]
                                r = q // widths[c]
                                col = q - r * widths[c]
                                if r < rects[c, blk, 0]:
                                    rects[c, blk, 0] = r
                                if col < rects[c, blk, 1]:
                                    rects[c, blk, 1] = col
                                if r > rects[c, blk, 2]:
                                    rects[c, blk, 2] = r
                                if col > rects[c, blk, 3]:
                                    rects[c, blk, 3] = col
                all_seen[blk] = bits


def voxel_lookup(grid: VoxelGrid, rig: Rig, scale: float, block: int = 4) -> VoxelLookup:
    """Project every voxel centre into every camera once (the rig is static).

    Parameters
    ----------
    grid : VoxelGrid
    rig : Rig
        At most :data:`MAX_CAMERAS` cameras.
    scale : float
        Resize factor of the masks against the camera's image (``PreprocessConfig.bgs_scale``).
    block : int
        Edge of the blocks of voxels for coarse-to-fine carving (``PreprocessConfig.carve_block``).
    """
    if block < 1:
        raise ValueError(f"block must be at least 1 voxel, got {block}")
    if len(rig) > MAX_CAMERAS:
        raise ValueError(f"volume carving supports at most {MAX_CAMERAS} cameras, the rig has {len(rig)}")
    centers = grid.centers()
    shapes = tuple(mask_shape(c, scale) for c in rig.cameras)
    offsets = np.zeros(len(rig) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([h * w for h, w in shapes])
    pixel = np.full((len(rig), grid.size), -1, dtype=np.int32)
    seen = np.zeros(grid.size, dtype=np.uint16)
    for c, cam in enumerate(rig.cameras):
        h, w = shapes[c]
        # the lookup is part of every worker's warm-up before it can take a task: one transform per camera
        uv, depth = cam.project_with_depth(centers)
        sx, sy = w / cam.width, h / cam.height
        col = np.floor((uv[:, 0] + 0.5) * sx)
        row = np.floor((uv[:, 1] + 0.5) * sy)
        ok = (depth > _MIN_DEPTH) & (col >= 0) & (col < w) & (row >= 0) & (row < h) & np.isfinite(uv).all(axis=1)
        pixel[c, ok] = offsets[c] + (row[ok] * w + col[ok]).astype(np.int64)
        seen[ok] |= np.uint16(1 << c)
    if offsets[-1] >= 2**31:
        raise ValueError("the masks of all cameras together must have fewer than 2**31 pixels; lower bgs_scale")
    nx, ny, nz = grid.shape
    n_blocks = (-(-nx // block)) * (-(-ny // block)) * (-(-nz // block))
    rects = np.empty((len(rig), n_blocks, 4), dtype=np.int32)
    block_seen = np.zeros(n_blocks, dtype=np.uint16)
    widths = np.array([w for _, w in shapes], dtype=np.int64)
    _block_rects(pixel, offsets, widths, grid.shape, int(block), rects, block_seen)
    for arr in (pixel, seen, rects, block_seen):
        arr.setflags(write=False)
    return VoxelLookup(
        grid=grid,
        cameras=tuple(rig.names),
        pixel=pixel,
        offsets=offsets,
        shapes=shapes,
        seen=seen,
        block=int(block),
        block_rects=rects,
        block_seen=block_seen,
    )


def lookup_arrays(lookup: VoxelLookup) -> dict[str, NDArray[np.generic]]:
    """A lookup as named arrays (to be kept outside the process; :func:`lookup_from_arrays` inverts it)."""
    return {
        "origin": lookup.grid.origin,
        "voxel_size": np.array(lookup.grid.voxel_size, dtype=np.float64),
        "grid_shape": np.array(lookup.grid.shape, dtype=np.int64),
        "cameras": np.array(lookup.cameras, dtype=np.str_),
        "pixel": lookup.pixel,
        "offsets": lookup.offsets,
        "shapes": np.array(lookup.shapes, dtype=np.int64).reshape(len(lookup.shapes), 2),
        "seen": lookup.seen,
        "block": np.array(lookup.block, dtype=np.int64),
        "block_rects": lookup.block_rects,
        "block_seen": lookup.block_seen,
    }


def lookup_from_arrays(arrays: Mapping[str, NDArray[np.generic]]) -> VoxelLookup:
    """The lookup of :func:`lookup_arrays`.

    Raises
    ------
    ValueError
        If an array is missing or its type or shape does not fit the others.
    """
    try:
        grid = VoxelGrid(
            origin=np.asarray(arrays["origin"], dtype=np.float64),
            voxel_size=float(arrays["voxel_size"]),
            shape=tuple(int(n) for n in arrays["grid_shape"]),  # type: ignore[arg-type]
        )
        cameras = tuple(str(c) for c in arrays["cameras"])
        shapes = tuple((int(h), int(w)) for h, w in np.asarray(arrays["shapes"]).reshape(-1, 2))
        block = int(arrays["block"])
        nx, ny, nz = grid.shape
        n_blocks = (-(-nx // block)) * (-(-ny // block)) * (-(-nz // block))
        want = {
            "pixel": (np.int32, (len(cameras), grid.size)),
            "offsets": (np.int64, (len(cameras) + 1,)),
            "seen": (np.uint16, (grid.size,)),
            "block_rects": (np.int32, (len(cameras), n_blocks, 4)),
            "block_seen": (np.uint16, (n_blocks,)),
        }
        out = {}
        for name, (dtype, shape) in want.items():
            arr = np.asarray(arrays[name])
            if arr.dtype != dtype or arr.shape != shape:
                raise ValueError(f"{name} must be {np.dtype(dtype)} {shape}, got {arr.dtype} {arr.shape}")
            arr.setflags(write=False)
            out[name] = arr
    except KeyError as exc:
        raise ValueError(f"a voxel lookup needs the array {exc.args[0]!r}") from None
    if len(shapes) != len(cameras):
        raise ValueError(f"a voxel lookup needs one mask shape per camera, got {len(shapes)} for {len(cameras)}")
    return VoxelLookup(
        grid=grid,
        cameras=cameras,
        pixel=out["pixel"],
        offsets=out["offsets"],
        shapes=shapes,
        seen=out["seen"],
        block=block,
        block_rects=out["block_rects"],
        block_seen=out["block_seen"],
    )


def pixels_per_metre(camera: Camera, point: FloatArray) -> float:
    """Image pixels spanned by one metre at a world ``point``, across the viewing ray (with distortion)."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    d = 0.05
    ray = p - camera.center
    ray /= np.linalg.norm(ray)
    side = np.cross(ray, [0.0, 0.0, 1.0])
    if np.linalg.norm(side) < 1e-6:
        side = camera.R[0].copy()
    side /= np.linalg.norm(side)
    up = np.cross(side, ray)
    uv = camera.project(np.stack([p - d * side, p + d * side, p - d * up, p + d * up]))
    horizontal = float(np.linalg.norm(uv[1] - uv[0]))
    vertical = float(np.linalg.norm(uv[3] - uv[2]))
    return math.sqrt(horizontal * vertical) / (2 * d)
