import numpy as np
import pytest

from services.body.model import DEFAULT_BODY
from services.geometry.rigs import default_rig
from services.preprocess import PreprocessConfig
from services.preprocess.carve import POPCOUNT, carve, carve_reference, select_cameras
from services.preprocess.grid import VoxelGrid, voxel_lookup
from services.render.model import ModelRenderer

ROOT = np.array([0.3, -0.2, 1.2])


@pytest.fixture(scope="module")
def rig():
    return default_rig()


@pytest.fixture(scope="module")
def lookup(rig):
    grid = VoxelGrid.from_bounds((-1.0, 1.3, -1.2, 1.1, 0.3, 2.0), 0.04)
    return voxel_lookup(grid, rig, 0.5, block=4)


@pytest.fixture(scope="module")
def silhouettes(rig):
    import cv2

    r = ModelRenderer(DEFAULT_BODY)
    pose = np.zeros(13)
    pose[3] = 0.8
    out = []
    for cam in rig.cameras:
        m = r.render(cam, pose, ROOT).silhouette.astype(np.uint8)
        out.append(cv2.resize(m, (320, 240), interpolation=cv2.INTER_AREA) > 0)
    return out


def test_popcount_table():
    assert POPCOUNT[0] == 0 and POPCOUNT[0b1011] == 3 and POPCOUNT[0xFFFF] == 16


@pytest.mark.parametrize("max_misses", [0, 1])
@pytest.mark.parametrize("usable", [0b111, 0b011])
def test_coarse_to_fine_carving_equals_the_voxel_by_voxel_reference(lookup, silhouettes, rng, max_misses, usable):
    cfg = PreprocessConfig(voxel_max_misses=max_misses)
    noisy = [m | (rng.random(m.shape) < 0.02) for m in silhouettes]
    a = carve(lookup, noisy, cfg, usable)
    b = carve_reference(lookup, noisy, cfg, usable)
    assert a.occupied.sum() > 500
    np.testing.assert_array_equal(a.occupied, b.occupied)
    np.testing.assert_array_equal(a.indices, np.flatnonzero(b.occupied))
    assert a.used == b.used and a.usable == b.usable == usable
    np.testing.assert_allclose(a.agreement, b.agreement, equal_nan=True)
    # votes agree wherever the coarse test looked (everywhere a voxel can be occupied)
    looked = a.votes > 0
    np.testing.assert_array_equal(a.votes[looked], b.votes[looked])


def test_carving_of_a_rendered_person_holds_its_torso_and_not_the_space_around(lookup, silhouettes):
    c = carve(lookup, silhouettes, PreprocessConfig())
    grid = lookup.grid
    occ = c.occupied.reshape(grid.shape)
    torso = np.floor((ROOT - grid.origin) / grid.voxel_size).astype(int)
    assert occ[tuple(torso)]
    far = np.floor((ROOT + np.array([0.6, 0.6, 0]) - grid.origin) / grid.voxel_size).astype(int)
    assert not occ[tuple(far)]
    centers = grid.centers()[c.indices]
    # the visual hull of three views hugs the body: the raised arm reaches 0.7 m, the bulk is the torso
    d = np.hypot(*(centers[:, :2] - ROOT[:2]).T)
    assert d.max() < 0.75 and np.percentile(d, 90) < 0.35
    assert c.used == 0b111 and np.all(c.agreement > 0.2)


def test_a_camera_with_an_empty_mask_is_left_out_and_the_others_carve(lookup, silhouettes):
    masks = [silhouettes[0], np.zeros_like(silhouettes[1]), silhouettes[2]]
    c = carve(lookup, masks, PreprocessConfig())
    assert c.used == 0b101
    assert c.agreement[1] == 0.0 and np.isnan(c.agreement[0]) and np.isnan(c.agreement[2])
    strict = carve(lookup, masks, PreprocessConfig(max_excluded_cameras=0))
    assert strict.occupied.sum() == 0 and c.occupied.sum() > 1000


def test_select_cameras_leaves_out_the_least_agreeing_up_to_the_limit():
    cfg = PreprocessConfig(camera_agreement_min=0.3, max_excluded_cameras=1)
    used, agreement = select_cameras(np.array([100, 100, 100, 0]), np.array([5, 10, 80, 0]), 0b1111, cfg)
    assert used == 0b1110
    np.testing.assert_allclose(agreement[:3], [0.05, 0.1, 0.8])
    assert np.isnan(agreement[3])
    used2, _ = select_cameras(
        np.array([100, 100, 100, 0]), np.array([5, 10, 80, 0]), 0b1111, PreprocessConfig(max_excluded_cameras=2)
    )
    assert used2 == 0b1110
    used3, _ = select_cameras(
        np.array([100, 100, 100, 0]),
        np.array([5, 10, 80, 0]),
        0b1111,
        PreprocessConfig(max_excluded_cameras=2, camera_agreement_min=0.3),
    )
    assert used3 == 0b1100


def test_a_camera_that_confirms_a_person_is_kept_despite_low_agreement():
    # the other two carve 100000 voxels (phantoms where their clutter crosses); camera 0 confirms 5000
    # of them (a person), camera 1 only 50 (blind)
    support, agree = np.array([100000, 100000, 100000]), np.array([5000, 50, 90000])
    cfg = PreprocessConfig(max_excluded_cameras=2)
    assert cfg.camera_keep_voxels == int(np.ceil(0.015 / 0.03**3))
    used, agreement = select_cameras(support, agree, 0b111, cfg)
    assert used == 0b101
    np.testing.assert_allclose(agreement, [0.05, 0.0005, 0.9])
    used0, _ = select_cameras(
        support, agree, 0b111, PreprocessConfig(max_excluded_cameras=2, camera_keep_confirmed_m3=0)
    )
    assert used0 == 0b100


def test_wrong_masks_are_refused(lookup, silhouettes):
    with pytest.raises(ValueError, match="need one mask per camera"):
        carve(lookup, silhouettes[:2], PreprocessConfig())
    with pytest.raises(ValueError, match=r"expected \(240, 320\)"):
        carve(lookup, [silhouettes[0], silhouettes[1], np.zeros((10, 10), bool)], PreprocessConfig())


def test_a_carved_person_explains_its_silhouettes_and_keeps_them_when_one_is_spoilt(lookup, silhouettes):
    from services.preprocess.people import find_people, silhouette_coverage

    cfg = PreprocessConfig(voxel_size_m=0.04, min_person_volume_m3=0.01)
    c = carve(lookup, silhouettes, cfg)
    people = find_people(c.indices, lookup.grid, cfg, lookup, c.used, silhouettes)
    assert len(people) == 1
    voxels = np.stack(np.unravel_index(c.indices, lookup.grid.shape), axis=1)
    cov = silhouette_coverage([people[0].voxels], voxels, lookup, silhouettes)
    assert np.all(cov > 0.9)
    # a large blob of clutter joined to the person in cam0: cam0 no longer explained, cams 1 and 2 are
    spoilt = [silhouettes[0].copy(), silhouettes[1], silhouettes[2]]
    rows, cols = np.nonzero(silhouettes[0])
    spoilt[0][rows.min() : rows.max(), cols.max() : cols.max() + 120] = True
    cov2 = silhouette_coverage([people[0].voxels], voxels, lookup, spoilt)
    assert cov2[0, 0] < 0.5 and np.all(cov2[0, 1:] > 0.9)
    c2 = carve(lookup, spoilt, cfg)
    assert len(find_people(c2.indices, lookup.grid, cfg, lookup, c2.used, spoilt)) == 1
