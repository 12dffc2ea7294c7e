import numpy as np
import pytest
from scipy import ndimage

from services.preprocess import PreprocessConfig
from services.preprocess.grid import VoxelGrid
from services.preprocess.people import clean_voxels, dilate_cube, erode_cube, find_people, voxel_groups

CUBE = ndimage.generate_binary_structure(3, 3)
GRID = VoxelGrid.from_bounds((-2.0, 2.0, -2.0, 2.0, 0.0, 2.1), 0.03)


def _box(occ, lo, hi, grid=GRID):
    """Fill the voxels whose centres lie in the box [lo, hi] (metres)."""
    a = np.ceil((np.asarray(lo) - grid.origin) / grid.voxel_size - 0.5).astype(int)
    b = np.floor((np.asarray(hi) - grid.origin) / grid.voxel_size - 0.5).astype(int)
    occ[a[0] : b[0] + 1, a[1] : b[1] + 1, a[2] : b[2] + 1] = True


def _person(occ, x, y, top=1.75, legs=True, arm=None):
    """A blocky person: head, torso, legs (optional), an arm held out towards ``arm`` (dx, dy, z)."""
    _box(occ, [x - 0.09, y - 0.09, top - 0.24], [x + 0.09, y + 0.09, top])
    _box(occ, [x - 0.18, y - 0.12, top - 0.82], [x + 0.18, y + 0.12, top - 0.25])
    if legs:
        _box(occ, [x - 0.15, y - 0.1, 0.0], [x + 0.15, y + 0.1, top - 0.8])
    if arm is not None:
        dx, dy, z = arm
        lo = np.minimum([x, y, z - 0.05], [x + dx, y + dy, z - 0.05]) - [0.04, 0.04, 0]
        hi = np.maximum([x, y, z + 0.05], [x + dx, y + dy, z + 0.05]) + np.array([0.04, 0.04, 0])
        _box(occ, lo, hi)


def test_separable_cube_morphology_equals_scipy(rng):
    a = rng.random((17, 13, 11)) < 0.3
    for it in (1, 2):
        np.testing.assert_array_equal(dilate_cube(a, it), ndimage.binary_dilation(a, CUBE, iterations=it))
        np.testing.assert_array_equal(erode_cube(a, it), ndimage.binary_erosion(a, CUBE, iterations=it))


def test_clean_voxels_equals_scipy_closing_of_the_padded_grid(rng):
    occ = np.zeros((40, 30, 20), dtype=bool)
    occ[5:25, 4:20, 3:15] = rng.random((20, 16, 12)) < 0.7
    cfg = PreprocessConfig(voxel_close_iterations=1, voxel_open_iterations=1)
    padded = np.pad(occ, 3)
    expect = ndimage.binary_opening(ndimage.binary_closing(padded, CUBE), CUBE)[3:-3, 3:-3, 3:-3]
    np.testing.assert_array_equal(clean_voxels(occ, cfg), expect)


def test_voxel_groups_keep_what_a_closing_could_join_together():
    ijk = np.array([[0, 0, 0], [1, 1, 1], [4, 0, 0], [20, 20, 20], [30, 30, 30], [31, 30, 30]])
    groups = voxel_groups(ijk, PreprocessConfig())
    sizes = sorted(len(g) for g in groups)
    assert sizes == [1, 2, 3]
    assert sum(len(g) for g in groups) == len(ijk)


def test_two_people_are_found_ordered_by_x_with_torso_positions():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, 0.6, -0.5)
    _person(occ, -0.8, 0.7, top=1.65)
    people = find_people(occ, GRID, PreprocessConfig())
    assert [p.detection.id for p in people] == [0, 1]
    a, b = (p.detection for p in people)
    # the one further left (smaller x) gets id 0
    np.testing.assert_allclose(a.position[:2], [-0.8, 0.7], atol=0.02)
    np.testing.assert_allclose(b.position[:2], [0.6, -0.5], atol=0.02)
    # the median of the upper body sits in the torso, ~0.5 m below the top
    assert 1.65 - 0.65 < a.position[2] < 1.65 - 0.35 and 1.75 - 0.65 < b.position[2] < 1.75 - 0.35
    assert a.height_m == pytest.approx(1.65, abs=0.03) and b.height_m == pytest.approx(1.75, abs=0.03)
    # the legs joined the person below body_min_z_m
    assert b.lower[2] == pytest.approx(0.0) and b.upper[2] == pytest.approx(b.height_m)
    np.testing.assert_allclose(b.lower[:2], [0.42, -0.62], atol=0.02)
    assert b.n_voxels == len(people[1].voxels)


def test_low_objects_and_small_clutter_are_no_people():
    occ = np.zeros(GRID.shape, dtype=bool)
    _box(occ, [-1, -1, 0], [-0.5, -0.5, 0.9])  # a table: too low
    _box(occ, [1.0, 1.0, 1.2], [1.1, 1.1, 1.8])  # a pole segment: too small
    _box(occ, [0.0, 0.0, 1.5], [0.8, 0.8, 1.7])  # a hanging board: too flat
    assert find_people(occ, GRID, PreprocessConfig()) == []
    _person(occ, 0.4, -1.2)
    assert len(find_people(occ, GRID, PreprocessConfig())) == 1


def test_people_touching_with_their_arms_are_split_at_their_heads():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, -0.35, 0.0, arm=(0.7, 0.0, 1.35))
    _person(occ, 0.35, 0.0, top=1.7)
    people = find_people(occ, GRID, PreprocessConfig())
    assert len(people) == 2
    np.testing.assert_allclose([p.detection.position[0] for p in people], [-0.35, 0.35], atol=0.06)
    merged = find_people(occ, GRID, PreprocessConfig(person_separation_m=1.0))
    assert len(merged) == 1


def test_a_raised_hand_does_not_make_a_second_person():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, 0.0, 0.0)
    _box(occ, [0.18, -0.04, 1.3], [0.6, 0.04, 1.4])  # upper arm out sideways
    _box(occ, [0.52, -0.04, 1.3], [0.6, 0.04, 1.95])  # forearm raised above the head
    people = find_people(occ, GRID, PreprocessConfig())
    assert len(people) == 1
    np.testing.assert_allclose(people[0].detection.position[:2], [0.0, 0.0], atol=0.06)


def test_find_people_accepts_flat_masks_and_index_lists():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, 0.2, 0.3)
    a = find_people(occ.ravel(), GRID, PreprocessConfig())
    b = find_people(np.flatnonzero(occ), GRID, PreprocessConfig())
    assert len(a) == len(b) == 1
    np.testing.assert_array_equal(a[0].voxels, b[0].voxels)
    assert find_people(np.zeros(0, dtype=np.int64), GRID, PreprocessConfig()) == []


def test_floating_huge_and_cut_off_components_are_no_people():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, 0.0, 0.0)
    # a phantom where the cones of clutter outside the grid cross: person-sized, but 1.3 m above the floor
    _box(occ, [1.0, -1.0, 1.3], [1.3, -0.7, 2.1])
    # a big block of clutter standing on the floor, 1 x 0.6 x 1.8 m
    _box(occ, [-1.6, 0.8, 0.0], [-0.6, 1.4, 1.8])
    # a person-shaped object cut off by the grid's side (x = -2 m)
    _box(occ, [-2.0, -1.2, 0.0], [-1.9, -0.9, 1.7])
    people = find_people(occ, GRID, PreprocessConfig())
    assert len(people) == 1
    np.testing.assert_allclose(people[0].detection.position[:2], [0.0, 0.0], atol=0.03)
    loose = PreprocessConfig(max_person_bottom_m=2.0, max_person_volume_m3=2.0, grid_side_margin_m=0.0)
    assert len(find_people(occ, GRID, loose)) == 4


def test_a_person_reaching_the_grid_side_with_the_torso_inside_is_kept():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, 1.55, 0.0, arm=(0.45, 0.0, 1.35))  # the hand touches the side at x = 2 m
    people = find_people(occ, GRID, PreprocessConfig())
    assert len(people) == 1 and people[0].detection.upper[0] == pytest.approx(2.0, abs=0.031)


def test_pieces_of_one_person_closer_than_the_merge_distance_are_joined():
    occ = np.zeros(GRID.shape, dtype=bool)
    _person(occ, 0.0, 0.0)
    # an arm raised above the head, cut off from the body by a gap in the masks, 0.38 m to the side
    _box(occ, [0.3, -0.05, 0.9], [0.45, 0.1, 2.0])
    people = find_people(occ, GRID, PreprocessConfig())
    assert len(people) == 1
    p = people[0]
    np.testing.assert_allclose(p.detection.position[:2], [0.0, 0.0], atol=0.03)
    assert p.detection.upper[0] == pytest.approx(0.45, abs=0.031)
    assert p.detection.n_voxels == len(p.voxels) == int(occ.sum())
    assert len(find_people(occ, GRID, PreprocessConfig(merge_distance_m=0.0))) == 2
