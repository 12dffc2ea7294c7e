import cv2
import numpy as np
import pytest

from services.geometry.rigs import default_rig
from services.preprocess import PreprocessConfig
from services.preprocess.grid import VoxelGrid, pixels_per_metre
from services.preprocess.people import Person
from services.preprocess.results import FramePreprocess, PersonDetection
from services.preprocess.views import grown_box, mask_bounds, mask_roi, person_view, roi_edges, splat, surface_voxels


def test_splat_draws_discs_inside_the_box_only():
    uv = np.array([[10.0, 10.0], [30.0, 12.0], [500.0, 500.0]])
    m = splat(uv, 2.0, (5, 5, 40, 20))
    assert m.shape == (20, 40)
    assert m[5, 5] and m[7, 25] and m[5, 7] and not m[5, 8]
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    assert m.sum() == 2 * disc.sum()  # two 5 x 5 discs, the third point is outside
    assert splat(uv, 2.0, (0, 0, 0, 0)).shape == (0, 0)


def test_surface_voxels_are_those_with_an_empty_neighbour(rng):
    occ = np.zeros((12, 12, 12), bool)
    occ[2:10, 3:9, 1:11] = True
    occ[5, 5, 5] = False  # a hole makes its 6 neighbours surface too
    ijk = np.argwhere(occ)
    surf = surface_voxels(ijk)
    padded = np.pad(occ, 1)
    brute = [
        tuple(v)
        for v in ijk
        if not all(padded[tuple(v + 1 + d)] for d in np.vstack([np.eye(3, dtype=int), -np.eye(3, dtype=int)]))
    ]
    assert {tuple(v) for v in surf} == set(brute)
    assert len(surf) == 8 * 6 * 10 - 6 * 4 * 8 + 6


def _box_person(grid, lo, hi):
    a = np.floor((np.asarray(lo) - grid.origin) / grid.voxel_size).astype(int)
    b = np.floor((np.asarray(hi) - grid.origin) / grid.voxel_size).astype(int)
    ijk = np.stack(np.meshgrid(*[np.arange(a[k], b[k]) for k in range(3)], indexing="ij"), -1).reshape(-1, 3)
    det = PersonDetection(
        id=0,
        position=(np.asarray(lo) + hi) / 2,
        lower=grid.origin + grid.voxel_size * ijk.min(0),
        upper=grid.origin + grid.voxel_size * (ijk.max(0) + 1),
        height_m=float(hi[2]),
        n_voxels=len(ijk),
    )
    return Person(det, ijk)


@pytest.mark.parametrize("mode", ["pixels_per_metre", "height"])
def test_person_view_roi_holds_the_projected_box_and_scales_it(mode):
    cam = default_rig().cameras[1]
    grid = VoxelGrid.from_bounds((-2, 2, -2, 2, 0, 2.1), 0.03)
    person = _box_person(grid, [-0.2, -0.15, 0.9], [0.2, 0.15, 1.7])
    frame = np.zeros((480, 640, 3), np.uint8)
    cfg = PreprocessConfig(scale_mode=mode, roi_margin=0.1)
    view = person_view(person, grid, cam, frame, None, cfg)
    corners = np.array([[x, y, z] for x in (-0.2, 0.2) for y in (-0.15, 0.15) for z in (0.9, 1.7)])
    uv = cam.project(corners)
    u0, v0, w, h = view.bbox
    assert view.visible and view.camera == "cam1" and view.person == 0
    assert view.mask.shape == (h, w) and view.edges.shape == (h, w) and not view.edges.any()
    assert u0 <= uv[:, 0].min() and v0 <= uv[:, 1].min() and u0 + w >= uv[:, 0].max() and v0 + h >= uv[:, 1].max()
    # the margin is 10 % of the box on each side: the ROI is not much bigger than the projection
    assert w < 1.35 * np.ptp(uv[:, 0]) and h < 1.35 * np.ptp(uv[:, 1])
    # the mask fills the projected box
    assert view.mask.mean() > 0.45
    if mode == "pixels_per_metre":
        assert view.scale * pixels_per_metre(cam, person.detection.position) == pytest.approx(87.0)
    else:
        assert view.scale * (h / 1.2) == pytest.approx(160.0, rel=0.05)


def test_a_person_outside_the_image_gets_an_empty_invisible_view():
    cam = default_rig().cameras[1]
    grid = VoxelGrid.from_bounds((-2, 2, -8, 8, 0, 2.1), 0.05)
    person = _box_person(grid, [-0.2, 6.0, 0.9], [0.2, 6.4, 1.7])
    view = person_view(person, grid, cam, np.zeros((480, 640, 3), np.uint8), None, PreprocessConfig())
    assert not view.visible and view.bbox[2] * view.bbox[3] == 0 and view.mask.size == 0


def test_edges_are_kept_near_the_mask_only():
    frame = np.zeros((100, 100, 3), np.uint8)
    frame[20:80, 20:50] = 200
    frame[20:80, 70:90] = 200
    mask = np.zeros((100, 100), bool)
    mask[20:80, 20:50] = True
    e = roi_edges(frame, (0, 0, 100, 100), mask, PreprocessConfig(edge_band_px=3))
    assert e[50, 18:23].any() and e[50, 47:53].any()
    assert not e[:, 60:].any()


def test_improved_mask_pastes_the_views_into_the_image():
    from services.preprocess.results import PersonView

    views = (
        PersonView(0, "a", (2, 3, 4, 2), 1.0, np.ones((2, 4), bool), np.zeros((2, 4), bool), True),
        PersonView(1, "a", (0, 0, 0, 0), 1.0, np.zeros((0, 0), bool), np.zeros((0, 0), bool), False),
        PersonView(0, "b", (0, 0, 1, 1), 1.0, np.ones((1, 1), bool), np.zeros((1, 1), bool), True),
    )
    fr = FramePreprocess(index=0, people=(), views=views, foreground={})
    m = fr.improved_mask("a", (10, 10))
    assert m.sum() == 8 and m[3:5, 2:6].all()
    assert [v.camera for v in fr.views_of(0)] == ["a", "b"]


def test_mask_bounds_are_the_first_and_last_column_and_row_of_the_mask():
    m = np.zeros((30, 50), bool)
    m[5:15, 10:30] = True
    m[20, 40] = True
    lo, hi = mask_bounds(m)
    assert lo.tolist() == [10.0, 5.0] and hi.tolist() == [40.0, 20.0]
    assert mask_bounds(np.zeros((4, 4), bool)) is None
    with pytest.raises(ValueError, match="2-D image"):
        mask_bounds(np.zeros((4, 4, 3), bool))


def test_mask_roi_is_the_bounding_box_grown_by_the_margin_and_clipped(rng):
    m = np.zeros((30, 50), bool)
    m[5:15, 10:30] = True
    assert mask_roi(m, 0.0) == (10, 5, 20, 10)
    # 19 x 9 pixels between the outermost centres, grown by half of that on every side
    assert mask_roi(m, 0.5) == (0, 0, 40, 20)
    assert mask_roi(m, 2.0) == (0, 0, 50, 30)
    assert mask_roi(np.zeros((30, 50), bool), 0.1) == (0, 0, 0, 0)
    for _ in range(20):
        r = rng.random((40, 60)) < 0.002
        if not r.any():
            continue
        rows, cols = np.nonzero(r)
        u0, v0, w, h = mask_roi(r, 0.0)
        assert (u0, v0, u0 + w - 1, v0 + h - 1) == (cols.min(), rows.min(), cols.max(), rows.max())
        u0, v0, w, h = mask_roi(r, 0.15)
        assert r[v0 : v0 + h, u0 : u0 + w].sum() == r.sum()


def test_grown_box_rounds_outwards_and_is_empty_outside_the_image():
    assert grown_box(np.array([10.2, 5.7]), np.array([20.2, 9.7]), 0.0, 640, 480) == (10, 5, 12, 6)
    assert grown_box(np.array([-30.0, -30.0]), np.array([-10.0, -10.0]), 0.1, 640, 480) == (0, 0, 0, 0)
    assert grown_box(np.array([700.0, 10.0]), np.array([720.0, 20.0]), 0.1, 640, 480) == (640, 9, 0, 0)
