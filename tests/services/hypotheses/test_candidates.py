import math

import numpy as np
import pytest

from services.bench.scenes import render_views
from services.body.model import forward_kinematics, joint_distance, wrap_angle
from services.geometry.camera import Camera, OrthographicCamera, Rig
from services.geometry.rigs import default_rig
from services.hypotheses.candidates import CrossViewTable, generate_candidates
from services.hypotheses.chamfer import distance_transform, score_pairs
from services.hypotheses.config import HypothesisConfig
from services.hypotheses.matching import viewer_angles
from services.hypotheses.rigs import elevations_for_rig, working_point
from services.render.model import ModelRenderer


def test_config_round_trip_and_errors():
    c = HypothesisConfig(n_best=50, min_foreground_views=1)
    assert HypothesisConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="n_best must be >= 1"):
        HypothesisConfig(n_best=0)
    with pytest.raises(ValueError, match="scale_source must be one of preprocess, geometry"):
        HypothesisConfig(scale_source="guess")
    with pytest.raises(ValueError, match="unknown hypotheses parameter"):
        HypothesisConfig.from_dict({"n_bset": 3})
    with pytest.raises(ValueError, match="must be an integer"):
        HypothesisConfig(n_best=2.5)  # type: ignore[arg-type]


def test_lookup_table_maps_each_pose_to_the_exemplar_of_the_same_world_angles(tiny_library):
    rig = default_rig()
    table = CrossViewTable(rig, tiny_library)
    grid = tiny_library.grid
    ids = np.arange(grid.n_poses)
    rel = grid.poses(ids)
    point = table.point
    assert np.allclose(point, working_point(rig)) and np.allclose(point, [0, 0, 1.1], atol=1e-6)
    for i in range(3):
        for j in range(3):
            if i == j:
                continue
            ai, _ = viewer_angles(rig.cameras[i], point)
            aj, el_j = viewer_angles(rig.cameras[j], point)
            world = rel[:, 0] + ai
            rel_j = wrap_angle(world - aj)
            shifted = grid.shifted(ids, table.shift(i, j, point))
            seen = grid.poses(shifted)
            # the same joint angles, at the heading state nearest to the pose's heading seen from camera j
            assert np.allclose(seen[:, 1:], rel[:, 1:])
            assert np.all(np.abs(wrap_angle(seen[:, 0] - rel_j)) <= grid.phi_step / 2 + 1e-9)
            eset = tiny_library.nearest_set(el_j)[0]
            assert np.array_equal(table.targets(i, j), np.asarray(eset.pose_exemplar)[shifted])
            ptr, tgt = table.exemplar_map(i, j)
            src = tiny_library.nearest_set(viewer_angles(rig.cameras[i], point)[1])[0]
            for e in (0, 5, src.n_exemplars - 1):
                assert set(tgt[ptr[e] : ptr[e + 1]].tolist()) == set(table.targets(i, j)[src.members_of(e)].tolist())


def test_lookup_target_looks_like_the_pose_seen_from_the_other_camera(tiny_library):
    """The table's exemplar resembles an orthographic render of the world pose from camera j; the opposite
    heading convention would not (this pins the sign of the azimuth conversion)."""
    rig = default_rig()
    table = CrossViewTable(rig, tiny_library)
    grid = tiny_library.grid
    rng = np.random.default_rng(5)
    view = tiny_library.sets[0].view
    eset = tiny_library.sets[0]
    renderer = ModelRenderer()
    right, wrong = [], []
    for p in rng.integers(0, grid.n_poses, size=12):
        pose = grid.poses(np.array([p]))[0]
        i, j = 0, 1
        ai, _ = viewer_angles(rig.cameras[i], table.point)
        aj, el = viewer_angles(rig.cameras[j], table.point)
        world = pose.copy()
        world[0] = pose[0] + ai
        cam = OrthographicCamera.from_angles(aj, el, view.pixels_per_metre, view.width, view.height, view.cx, view.cy)
        rendering = renderer.render_orthographic(cam, world)
        dt = distance_transform(rendering.edges())
        for bucket, shift in ((right, table.shift(i, j, table.point)), (wrong, -table.shift(i, j, table.point))):
            ex = int(eset.pose_exemplar[grid.shifted(np.array([p]), shift)[0]])
            d = score_pairs(
                dt, eset.tpl_ptr, eset.tpl_pts, np.array([ex]), np.array([view.cx]), np.array([view.cy]), 8.0
            )
            bucket.append(float(d[0]))
    assert np.median(right) < 1.5 and np.median(right) < 0.5 * np.median(wrong)


def test_true_pose_is_among_the_candidates_on_clean_renders(tiny_library):
    rig = default_rig()
    rng = np.random.default_rng(11)
    config = HypothesisConfig()
    found, heading_err = [], []
    for _ in range(5):
        pose = tiny_library.poses(rng.integers(0, tiny_library.n_poses, size=1))[0].copy()
        pose[0] = rng.uniform(-np.pi, np.pi)
        root = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 1.15])
        frame = render_views(rig, pose[None], root[None], rng, root_noise_m=0.03).preprocess
        c = generate_candidates(frame, rig, tiny_library, config)[0]
        assert 0 < len(c) <= config.max_candidates
        assert np.all(np.diff(c.scores) >= 0)
        assert c.poses.shape == (len(c), 13) and c.roots.shape == (len(c), 3) and c.view_scores.shape == (len(c), 3)
        d = joint_distance(forward_kinematics(c.poses, c.roots), forward_kinematics(pose, root))
        best = int(np.argmin(d))
        found.append(d[best])
        heading_err.append(abs(float(wrap_angle(c.poses[best, 0] - pose[0]))))
        assert np.linalg.norm(c.roots[best] - root) < 0.1
        assert set(c.stats["views"]) == set(rig.names)
    assert np.max(found) < 0.10 and np.median(found) < 0.06
    # the heading grid is view-relative: each camera's grid is offset by its azimuth
    assert np.max(heading_err) <= tiny_library.grid.phi_step / 2 + math.radians(3)


def test_views_outside_the_library_elevations_are_skipped(tiny_library):
    rig = default_rig()
    top = Camera.look_at("top", eye=[0.3, 0.0, 6.0], target=[0.0, 0.0, 1.1], width=640, height=480, fx=555.0)
    rig2 = Rig(cameras=(*rig.cameras, top), fps=rig.fps)
    rng = np.random.default_rng(2)
    pose = tiny_library.poses(np.array([10]))[0]
    frame = render_views(rig2, pose[None], np.array([[0.0, 0.0, 1.15]]), rng).preprocess
    c = generate_candidates(frame, rig2, tiny_library, HypothesisConfig())[0]
    assert "top" in c.stats["skipped"] and "exemplar set" in c.stats["skipped"]["top"]
    assert len(c) > 0 and set(np.unique(c.source_view)) <= {0, 1, 2}
    assert elevations_for_rig(rig2, spacing_deg=15.0)[-1] > 60


def test_edges_at_another_scale_are_brought_to_the_exemplar_scale(tiny_library):
    """A rig of half-resolution cameras sees the person at half the pixels; the canvas undoes it."""
    rig = default_rig()
    small = Rig(cameras=tuple(c.rescaled(0.5) for c in rig.cameras), fps=rig.fps)
    rng = np.random.default_rng(8)
    pose = tiny_library.poses(np.array([123]))[0].copy()
    root = np.array([0.3, -0.2, 1.15])
    res = []
    for r in (rig, small):
        frame = render_views(r, pose[None], root[None], rng).preprocess
        for source in ("preprocess", "geometry"):
            c = generate_candidates(frame, r, tiny_library, HypothesisConfig(scale_source=source))[0]
            d = joint_distance(forward_kinematics(c.poses, c.roots), forward_kinematics(pose, root))
            res.append(d.min())
    assert max(res) < 0.10 and res[0] == pytest.approx(res[1], abs=0.02)


def test_compiled_expansion_equals_the_numpy_reference(tiny_library):
    from services.hypotheses import candidates as C

    rig = default_rig()
    rng = np.random.default_rng(4)
    pose = tiny_library.poses(np.array([77]))[0].copy()
    pose[0] = 1.0
    frame = render_views(rig, pose[None], np.array([[0.4, 0.3, 1.15]]), rng, root_noise_m=0.02).preprocess
    a = generate_candidates(frame, rig, tiny_library, HypothesisConfig(max_candidates=100000))[0]
    calls = []
    real = C._expand

    def via_reference(kept, mi, match_ex, own, eset, library, other, grid, stride=1):
        calls.append(1)
        table = C.cross_view_table(rig, library)
        return C._expand_reference(kept, mi, match_ex, own, eset, library, table, other, grid)

    C._expand = via_reference
    try:
        b = generate_candidates(frame, rig, tiny_library, HypothesisConfig(max_candidates=100000))[0]
    finally:
        C._expand = real
    assert calls and len(a) == len(b) > 100
    assert np.allclose(a.scores, b.scores) and np.allclose(a.poses, b.poses) and np.allclose(a.roots, b.roots)
    assert np.allclose(a.view_scores, b.view_scores, equal_nan=True)
    c = generate_candidates(frame, rig, tiny_library, HypothesisConfig(cross_view_search_px=1))[0]
    assert len(c) > 0 and np.all(c.scores[: len(c)] <= a.scores[len(c) - 1] + 1e-9)


def test_two_people_get_their_own_candidates_and_an_unseen_one_none(tiny_library):
    rig = default_rig()
    rng = np.random.default_rng(21)
    poses = tiny_library.poses(np.array([40, 3000])).copy()
    poses[:, 0] = [0.5, -2.0]
    roots = np.array([[-0.9, -0.5, 1.15], [0.8, 0.7, 1.15]])
    frame = render_views(rig, poses, roots, rng, root_noise_m=0.02).preprocess
    out = generate_candidates(frame, rig, tiny_library, HypothesisConfig())
    assert sorted(out) == [0, 1]
    for k in (0, 1):
        d = joint_distance(forward_kinematics(out[k].poses, out[k].roots), forward_kinematics(poses[k], roots[k]))
        assert d.min() < 0.08
        assert np.all(np.linalg.norm(out[k].roots - roots[k], axis=1) < 0.7)
    # a person outside every camera's view gets an empty candidate list, with the reasons
    far = render_views(rig, poses[:1], np.array([[30.0, 0.0, 1.15]]), rng).preprocess
    c = generate_candidates(far, rig, tiny_library, HypothesisConfig())[0]
    assert len(c) == 0 and c.poses.shape == (0, 13) and set(c.stats["skipped"]) == set(rig.names)
