import numpy as np
import pytest

from services.body.model import POSE_INDEX
from services.verify import (
    GROUPS,
    Measurer,
    VerifyConfig,
    acquire_texture,
    normalised_rgb,
    observe,
)
from services.verify.measures import _contour_sums, contour_sums, contour_sums_reference
from tests.services.verify.conftest import ROOT, true_pose


def test_compiled_chamfer_sums_match_the_reference():
    rng = np.random.default_rng(0)
    labels = np.zeros((40, 50), np.uint8)
    labels[5:30, 8:20] = 1
    labels[12:38, 18:45] = 4
    labels[20:25, 30:49] = 8
    distance = rng.uniform(0, 9, size=labels.shape).astype(np.float32)
    group_of = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 0], dtype=np.int64)
    points = rng.integers(0, 40, size=(60, 2)).astype(np.int64)
    a, back_a = _contour_sums(labels, distance, group_of, points, 7.5)
    b, back_b = contour_sums_reference(labels, distance, group_of, points, 7.5)
    np.testing.assert_allclose(a, b, rtol=1e-6)
    assert back_a == pytest.approx(back_b, abs=1e-3)
    empty, back = _contour_sums(np.zeros((5, 5), np.uint8), distance[:5, :5], group_of, points[:0], 3.0)
    assert empty.sum() == 0 and np.isnan(back)
    checked, back_c = contour_sums(labels, distance, group_of, points, 7.5)
    assert np.array_equal(checked, a) and back_c == back_a


def test_contour_sums_refuse_labels_without_a_group_and_mismatched_images():
    labels = np.zeros((6, 7), np.uint8)
    labels[2:4, 2:5] = 3
    distance = np.ones((6, 7), np.float32)
    none = np.zeros((0, 2), np.int64)
    with pytest.raises(ValueError, match="group_of has 3 entries, the labels go up to 3"):
        contour_sums(labels, distance, np.zeros(3, np.int64), none, 2.0)
    with pytest.raises(ValueError, match="distance of its shape"):
        contour_sums(labels, distance[:5], np.zeros(4, np.int64), none, 2.0)
    with pytest.raises(ValueError, match="group_of must be a 1-D array of groups >= 0"):
        contour_sums(labels, distance, -np.ones(4, np.int64), none, 2.0)
    with pytest.raises(ValueError, match=r"points must be an \(M, 2\) integer array"):
        contour_sums(labels, distance, np.zeros(4, np.int64), np.zeros((2, 3)), 2.0)
    sums, back = contour_sums(labels, distance, np.zeros(4, np.int64), none, 2.0)
    assert sums[0].tolist() == [6.0, 6.0] and np.isnan(back)


def test_true_pose_is_near_zero_and_perturbed_poses_are_farther(clean):
    rig, frame, _ = clean
    config = VerifyConfig()
    obs = observe(frame, 0, rig, config)
    assert [o.camera_index for o in obs] == [0, 1, 2]
    m = Measurer(config)
    rng = np.random.default_rng(3)
    P = [true_pose()] + [true_pose() + rng.normal(0, 0.35, 13) for _ in range(12)]
    X = [ROOT] + [ROOT + rng.normal(0, 0.04, 3) for _ in range(12)]
    d = m.measure(obs, np.array(P), np.array(X))
    assert d.views.shape == (13, 3) and d.parts.shape == (13, 3, len(GROUPS))
    # the verification mesh is coarser than the rendering's: about a pixel apart
    assert np.all(d.views[0] < 1.5)
    assert np.all(d.shape_sum[1:] > d.shape_sum[0] + 1.0)
    assert np.all(np.isfinite(d.parts[0]))


def test_per_part_distance_isolates_the_moved_arm(clean):
    rig, frame, _ = clean
    config = VerifyConfig()
    obs = observe(frame, 0, rig, config)
    moved = true_pose()
    moved[POSE_INDEX["r_shoulder_theta"]] -= 0.9
    d = Measurer(config).measure(obs, np.array([true_pose(), moved]), np.array([ROOT, ROOT]))
    parts = np.nansum(d.parts, axis=1)
    r = GROUPS.index("right_arm")
    l = GROUPS.index("left_arm")
    assert parts[1, r] > parts[0, r] + 3.0
    assert parts[1, l] == pytest.approx(parts[0, l], abs=0.6)


def test_texture_of_the_true_pose_matches_and_a_turned_pose_does_not(clean):
    rig, frame, images = clean
    config = VerifyConfig()
    m = Measurer(config)
    tex = acquire_texture(m, list(rig.cameras), [images[c] for c in rig.names], true_pose(), ROOT)
    assert tex.valid.mean() > 0.5
    obs = observe(frame, 0, rig, config, images)
    turned = true_pose()
    turned[POSE_INDEX["torso_phi"]] += np.pi
    d = m.measure(obs, np.array([true_pose(), turned]), np.array([ROOT, ROOT]), tex)
    assert d.texture is not None
    assert np.all(d.texture[0] < 0.05)
    assert np.nanmean(d.texture[1]) > 2 * np.nanmean(d.texture[0]) + 0.02


def test_normalised_rgb_ignores_global_light_changes():
    img = np.random.default_rng(4).integers(20, 120, size=(30, 40, 3)).astype(np.uint8)
    np.testing.assert_allclose(normalised_rgb(img), normalised_rgb((img * 2).astype(np.uint8)), atol=1e-6)
    assert normalised_rgb(img).sum(axis=2).mean() == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        normalised_rgb(img[:, :, 0])


def test_observe_names_a_missing_person(clean):
    rig, frame, _ = clean
    with pytest.raises(ValueError, match="no person 5"):
        observe(frame, 5, rig, VerifyConfig())
