import numpy as np
import pytest

from services.geometry.camera import Camera, Rig
from services.geometry.rigs import default_rig
from services.preprocess import PreprocessConfig
from services.preprocess.grid import VoxelGrid, auto_bounds, mask_shape, pixels_per_metre, voxel_lookup


def test_grid_from_bounds_covers_them_with_whole_voxels():
    g = VoxelGrid.from_bounds((-1.0, 1.0, -0.5, 0.52, 0.0, 2.0), 0.1)
    assert g.shape == (20, 11, 20) and g.size == 20 * 11 * 20
    np.testing.assert_allclose(g.upper, [1.0, 0.6, 2.0])
    c = g.centers()
    np.testing.assert_allclose(c[0], [-0.95, -0.45, 0.05])
    # flat order is C order of (nx, ny, nz): z fastest
    np.testing.assert_allclose(c[1], [-0.95, -0.45, 0.15])
    np.testing.assert_allclose(g.centers(np.array([[19, 10, 19]])), [[0.95, 0.55, 1.95]])


def test_auto_bounds_of_the_default_rig_is_the_shared_floor_area():
    cfg = PreprocessConfig()
    x0, x1, y0, y1, z0, z1 = auto_bounds(default_rig(), cfg)
    assert (z0, z1) == (0.0, 2.4)
    # about the 4 x 4 m floor area of the benchmark; the cameras (3.9 m out) are outside
    assert -2.4 < x0 < -2.0 and 1.9 < x1 < 2.2 and -2.4 < y0 < -2.0 and 2.0 < y1 < 2.4
    # the bounding box (grown by the margin) of where every camera sees 0.5 and 1.8 m above the floor
    xs = np.arange(-3.0, 3.0, 0.02)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    ok = np.ones(X.size, dtype=bool)
    for z in (0.5, 1.8):
        pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
        for c in default_rig().cameras:
            ok &= c.in_image(c.project(pts)) & (c.depth(pts) > 0)
    inside = np.stack([X.ravel(), Y.ravel()], axis=1)[ok]
    m = cfg.coverage_margin_m
    expect = [inside[:, 0].min() - m, inside[:, 0].max() + m, inside[:, 1].min() - m, inside[:, 1].max() + m]
    np.testing.assert_allclose([x0, x1, y0, y1], expect, atol=cfg.coverage_step_m)


def test_auto_bounds_refuses_cameras_without_a_common_view():
    a = Camera.look_at("a", [0, 0, 2], [5, 0, 1], 320, 240, 300.0)
    b = Camera.look_at("b", [0, 0.5, 2], [-5, 0.5, 1], 320, 240, 300.0)
    with pytest.raises(ValueError, match="share no field of view"):
        auto_bounds(Rig((a, b)), PreprocessConfig())


def test_lookup_pixels_are_the_projected_voxel_centres(rng):
    rig = default_rig()
    grid = VoxelGrid.from_bounds((-1, 1, -1, 1, 0.5, 1.5), 0.05)
    lk = voxel_lookup(grid, rig, 0.5, block=3)
    assert lk.shapes == ((240, 320),) * 3 and list(lk.offsets) == [0, 76800, 153600, 230400]
    idx = rng.choice(grid.size, 300, replace=False)
    centers = grid.centers()[idx]
    for c, cam in enumerate(rig.cameras):
        uv = cam.project(centers)
        col = np.floor((uv[:, 0] + 0.5) * 0.5).astype(int)
        row = np.floor((uv[:, 1] + 0.5) * 0.5).astype(int)
        inside = (col >= 0) & (col < 320) & (row >= 0) & (row < 240)
        p = lk.pixel[c, idx]
        np.testing.assert_array_equal(p[inside], lk.offsets[c] + row[inside] * 320 + col[inside])
        assert np.all(p[~inside] == -1)
        assert np.array_equal((lk.seen[idx] >> c) & 1 == 1, inside)


def test_block_rectangles_hold_the_pixels_of_their_voxels():
    rig = default_rig()
    grid = VoxelGrid.from_bounds((-0.5, 0.5, -0.5, 0.5, 0.8, 1.4), 0.05)
    b = 4
    lk = voxel_lookup(grid, rig, 0.5, block=b)
    bx, by, bz = lk.block_shape
    assert (bx, by, bz) == (5, 5, 3)
    ijk = np.indices(grid.shape).reshape(3, -1).T
    blk = ((ijk[:, 0] // b) * by + ijk[:, 1] // b) * bz + ijk[:, 2] // b
    for c in range(3):
        p = lk.pixel[c] - lk.offsets[c]
        ok = lk.pixel[c] >= 0
        row, col = p // 320, p % 320
        r = lk.block_rects[c, blk]
        assert np.all((row[ok] >= r[ok, 0]) & (row[ok] <= r[ok, 2]) & (col[ok] >= r[ok, 1]) & (col[ok] <= r[ok, 3]))
        # a block is fully seen exactly when all its voxels are
        full = np.ones(lk.block_seen.shape, dtype=bool)
        np.logical_and.at(full, blk, ok)
        assert np.array_equal(full, (lk.block_seen >> c) & 1 == 1)


def test_mask_shape_rounds_like_cv2_resize():
    cam = default_rig().cameras[0]
    assert mask_shape(cam, 0.5) == (240, 320) and mask_shape(cam, 0.25) == (120, 160)


def test_pixels_per_metre_is_focal_over_distance_without_distortion():
    cam = Camera.look_at("c", [0, -4, 1.5], [0, 0, 1.5], 640, 480, 500.0)
    assert pixels_per_metre(cam, np.array([0.0, 0.0, 1.5])) == pytest.approx(500.0 / 4.0, rel=1e-3)
