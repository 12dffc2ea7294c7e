from dataclasses import replace

import numpy as np
import pytest

from services.body.model import POSE_INDEX, posed_vertices
from services.verify import (
    GROUPS,
    Measurer,
    TextureModel,
    VerifyConfig,
    ViewObservation,
    acquire_texture,
    normalised_rgb,
    observe,
    texture_distance,
)
from services.verify.measures import (
    _contour_sums,
    contour_sums,
    contour_sums_reference,
    render_canvas,
    texture_distance_reference,
)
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


def test_render_canvas_holds_the_window_and_the_model():
    uv = np.array([[10.0, 12.0], [30.5, 20.2], [18.0, 35.9]])
    z = np.ones(3)
    assert render_canvas(uv, z, 50, 40) == (0, 0, 50, 40)
    # reaching out to the left and below: the canvas grows by the model and a pixel to spare
    assert render_canvas(uv - np.array([15.0, 0.0]), z, 50, 40) == (-6, 0, 56, 40)
    assert render_canvas(uv + np.array([0.0, 10.0]), z, 50, 40) == (0, 0, 50, 47)
    assert render_canvas(uv - np.array([10.0, 0.0]), z, 50, 40) == (-1, 0, 51, 40)
    # nowhere near the window, or behind the camera: nothing to render
    assert render_canvas(uv + np.array([100.0, 0.0]), z, 50, 40) is None
    assert render_canvas(uv, -z, 50, 40) is None
    # at most max(w, h) beyond the window on each side
    assert render_canvas(np.array([[-500.0, -500.0], [20.0, 20.0]]), np.ones(2), 50, 40) == (-50, -50, 100, 90)


def whole_image(ob, pad_image):
    """The same observation with the whole image as its window, the cap outside the original window."""
    u0, v0, w, h = ob.window
    cam = ob.camera
    distance = np.full((cam.height, cam.width), ob.cap, np.float32)
    distance[v0 : v0 + h, u0 : u0 + w] = ob.distance
    image = None
    if pad_image:
        image = np.full((cam.height, cam.width, 3), np.nan, np.float32)
        image[v0 : v0 + h, u0 : u0 + w] = ob.image
    contour = ob.contour + np.array([v0, u0])
    window = (0, 0, cam.width, cam.height)
    return ViewObservation(ob.camera_index, cam, window, distance, ob.scale, ob.cap, image, contour)


def test_a_model_reaching_out_of_the_window_is_measured_as_in_the_whole_image_capped_outside_it(clean):
    rig, frame, images = clean
    config = VerifyConfig()
    m = Measurer(config)
    tex = acquire_texture(m, list(rig.cameras), [images[c] for c in rig.names], true_pose(), ROOT)
    obs = observe(frame, 0, rig, config, images)
    full = [whole_image(o, True) for o in obs]
    rng = np.random.default_rng(11)
    # the truth, and hypotheses shifted by up to 60 cm: partly or wholly out of some windows
    P = np.array([true_pose()] + [true_pose() + rng.normal(0, 0.2, 13) for _ in range(8)])
    X = np.array([ROOT] + [ROOT + rng.uniform(-0.6, 0.6, 3) * [1, 1, 0.5] for _ in range(8)])
    d = m.measure(obs, P, X, tex)
    ref = m.measure(full, P, X, tex)
    reaching = 0
    for o in obs:
        uv = o.camera.project(posed_vertices(m.mesh, P, X, m.body).reshape(-1, 3)) - o.window[:2]
        for n in range(len(P)):
            c = render_canvas(uv.reshape(len(P), -1, 2)[n], np.ones(uv.shape[0] // len(P)), *o.window[2:])
            reaching += c is not None and c != (0, 0, *o.window[2:])
    assert reaching >= 4
    assert np.all(np.isfinite(d.views)) and np.all(np.isfinite(d.parts)) and np.all(np.isfinite(d.texture))
    np.testing.assert_allclose(d.views, ref.views, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(d.parts, ref.parts, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(d.texture, ref.texture, rtol=1e-6, atol=1e-6)


def test_a_view_the_model_leaves_counts_the_cap(clean):
    rig, frame, images = clean
    config = VerifyConfig()
    m = Measurer(config)
    tex = acquire_texture(m, list(rig.cameras), [images[c] for c in rig.names], true_pose(), ROOT)
    obs = observe(frame, 0, rig, config, images)
    gone = ROOT + np.array([0.0, 0.0, 30.0])  # far above every camera's view
    d = m.measure(obs, np.array([true_pose(), true_pose()]), np.array([ROOT, gone]), tex)
    assert d.shape_count.tolist() == [3, 3]
    np.testing.assert_array_equal(d.views[1], np.full(3, config.dt_cap_px))
    np.testing.assert_array_equal(d.parts[1], np.full((3, len(GROUPS)), config.dt_cap_px))
    np.testing.assert_array_equal(d.texture[1], np.full(3, config.texture_cap))
    assert np.all(d.views[0] < 1.5)
    # without images the texture is measured nowhere, for every hypothesis alike
    plain = m.measure(observe(frame, 0, rig, config), np.array([true_pose(), true_pose()]), np.array([ROOT, gone]), tex)
    assert plain.texture is not None and np.isnan(plain.texture).all()


def test_texture_distance_is_truncated_and_counts_the_cap_without_colour():
    texture = TextureModel(np.array([[0.0, 0.0, 0.0], [0.1, 0.1, 0.1]], np.float32), np.array([True, True]))
    ids = np.array([[0, 0, 1, -1]], np.int32)
    image = np.array([[[0.3, 0.4, 0.0], [2.0, 0.0, 0.0], [np.nan, np.nan, np.nan], [0.0, 0.0, 0.0]]], np.float32)
    # 0.5, 2.0 truncated to 1.0, no colour: 1.0; the background pixel is not the model's
    assert texture_distance(ids, image, texture, 1.0) == pytest.approx((0.5 + 1.0 + 1.0) / 3)
    untextured = TextureModel(texture.colors, np.array([False, False]))
    assert texture_distance(ids, image, untextured, 0.7) == 0.7


def test_the_compiled_texture_distance_agrees_with_the_reference():
    rng = np.random.default_rng(3)
    texture = TextureModel(rng.uniform(0, 0.6, (40, 3)).astype(np.float32), rng.uniform(size=40) < 0.7)
    ids = rng.integers(-1, 40, (30, 25)).astype(np.int32)
    image = rng.uniform(0, 0.6, (30, 25, 3)).astype(np.float32)
    image[::7, ::5] = np.nan
    got = texture_distance(ids, image, texture, 0.3)
    assert got == pytest.approx(texture_distance_reference(ids, image, texture, 0.3), rel=1e-9)
    with pytest.raises(ValueError, match="face ids reach"):
        texture_distance(ids + 50, image, texture, 0.3)


def test_a_visible_view_without_edges_takes_part_and_an_invisible_one_does_not(clean):
    rig, frame, _ = clean
    config = VerifyConfig()
    blank = replace(frame.views[1], edges=np.zeros_like(frame.views[1].edges))
    hidden = replace(frame.views[2], visible=False)
    f = replace(frame, views=(frame.views[0], blank, hidden))
    obs = observe(f, 0, rig, config)
    assert [o.camera_index for o in obs] == [0, 1]
    assert np.all(obs[1].distance == obs[1].cap)
