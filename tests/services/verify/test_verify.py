import numpy as np
import pytest

from services.body.model import forward_kinematics
from services.io.likelihoods import read_likelihoods
from services.verify import (
    GROUPS,
    Gamma,
    Likelihoods,
    Measurer,
    VerifyConfig,
    acquire_texture,
    leader_clusters,
    observe,
    score,
    verify,
)
from services.verify.fit import ClusterRecord, clustered_outcome, cross_validate_margin, margin_figures
from tests.services.verify.conftest import ROOT, render_frame, telephoto_rig, true_pose

LIK = Likelihoods(Gamma(4.0, 0.4), {g: Gamma(3.0, 0.6) for g in GROUPS})


def hypotheses(n=60, seed=5):
    rng = np.random.default_rng(seed)
    P = np.array([true_pose() + rng.normal(0, 0.3, 13) for _ in range(n)])
    X = np.array([ROOT + rng.normal(0, 0.05, 3) for _ in range(n)])
    k = n // 2
    P[k], X[k] = true_pose(), ROOT  # the truth, somewhere in the middle of the list
    return P, X, k


def test_leader_clusters_against_brute_force():
    rng = np.random.default_rng(0)
    J = forward_kinematics(rng.normal(0, 0.5, (80, 13)), rng.normal(0, 0.1, (80, 3)))
    labels, leaders = leader_clusters(J, 0.12)
    d = np.linalg.norm(J[:, None] - J[None], axis=-1).mean(axis=-1)
    for i in range(80):
        earlier = [c for c, lead in enumerate(leaders) if lead < i or lead == i]
        first = next(c for c in earlier if d[i, leaders[c]] <= 0.12)
        assert labels[i] == first
    assert np.all(labels[leaders] == np.arange(len(leaders)))
    assert len(leader_clusters(J, 100.0)[1]) == 1
    with pytest.raises(ValueError, match=r"\(N, 8, 3\)"):
        leader_clusters(J[:, :3], 0.1)


def test_verification_ranks_the_true_pose_first(clean):
    rig, frame, _ = clean
    config = VerifyConfig(expand_margin=None)
    P, X, k = hypotheses()
    v = verify(observe(frame, 0, rig, config), P, X, LIK, config, Measurer(config))
    assert v.index[0] == k and len(v) == len(P)
    assert np.all(np.diff(v.log_likelihood) <= 0)
    np.testing.assert_allclose(v.poses[0], true_pose())
    assert v.stats["evaluated"] == len(P)


def test_clustering_with_the_threshold_off_never_drops_the_best(clean):
    rig, frame, _ = clean
    P, X, _ = hypotheses(seed=8)
    obs = observe(frame, 0, rig, VerifyConfig())
    m = Measurer(VerifyConfig())
    full = verify(obs, P, X, LIK, VerifyConfig(cluster=False), m)
    for margin in (None, 1e9):
        c = verify(obs, P, X, LIK, VerifyConfig(expand_margin=margin, cluster_radius_m=0.3), m)
        assert c.index[0] == full.index[0]
        np.testing.assert_array_equal(np.sort(c.index), np.arange(len(P)))
    tight = verify(obs, P, X, LIK, VerifyConfig(expand_margin=0.0, cluster_radius_m=0.3), m)
    assert tight.stats["evaluated"] < len(P) and tight.stats["prototypes"] < len(P)
    # what is evaluated scores exactly as without clustering
    lookup = dict(zip(full.index.tolist(), full.log_likelihood.tolist(), strict=True))
    np.testing.assert_allclose(tight.log_likelihood, [lookup[i] for i in tight.index.tolist()])


def test_clustered_outcome_and_cross_validation_on_known_records():
    rng = np.random.default_rng(1)
    records = []
    for s in range(6):
        for _ in range(10):
            n = 30
            ll = rng.normal(0, 5, n)
            labels = rng.integers(0, 6, n)
            labels[:6] = np.arange(6)
            leaders = np.arange(6)
            records.append(ClusterRecord(f"seq{s}", ll, rng.uniform(0, 40, n), labels, leaders))
    r = records[0]
    top, n = clustered_outcome(r, None)
    assert top == int(np.argmax(r.log_likelihood)) and n == 30
    for margin in (0.0, 3.0, 100.0):
        top, n = clustered_outcome(r, margin)
        lead = r.log_likelihood[r.leaders]
        keep = np.isin(r.labels, np.flatnonzero(lead >= lead.max() - margin))
        keep[r.leaders] = True  # every prototype is evaluated
        assert n == keep.sum()
        assert top == np.flatnonzero(keep)[np.argmax(r.log_likelihood[keep])]
    assert margin_figures(records, 1e9)["agreement"] == 1.0
    cv = cross_validate_margin(records, margins=(0.0, 2.0, 1e9), tolerance_cm=0.0, folds=3)
    assert cv["folds"] == 3 and cv["margin"] in (0.0, 2.0, 1e9)
    assert cv["held_out"]["speedup"] >= 1.0
    with pytest.raises(ValueError, match="at least 2 groups"):
        cross_validate_margin(records[:10])


def test_a_hypothesis_moved_out_of_one_view_scores_worse_than_the_true_one():
    rig = telephoto_rig()
    _, frame, _ = render_frame(true_pose(), ROOT, rig=rig)
    config = VerifyConfig(expand_margin=None)
    obs = observe(frame, 0, rig, config)
    assert [o.camera.name for o in obs] == ["near", "far"]
    # 2.5 m along the far camera's axis: out of the near camera's window, nearly unchanged in the far one
    moved = ROOT - 2.5 * rig.cameras[1].optical_axis
    P, X = np.array([true_pose(), true_pose()]), np.array([ROOT, moved])
    m = Measurer(config)
    d = m.measure(obs, P, X)
    assert d.views[1, 0] == config.dt_cap_px and d.views[1, 1] < 1.0
    fit = read_likelihoods()
    # scored over the far view alone, the moved hypothesis would win (about -1.4 against -1.8 here)
    assert fit.shape_log_likelihood(d.views[1, 1], 1) > fit.shape_log_likelihood(d.views[0].sum(), 2)
    v = verify(obs, P, X, fit, config, m)
    assert v.index.tolist() == [0, 1] and v.cameras.tolist() == [2, 2]
    assert v.log_likelihood[0] > v.log_likelihood[1] + 5.0
    assert np.all(v.part_log_likelihood[0] > v.part_log_likelihood[1])


def test_a_missing_texture_term_is_neutral(clean):
    rig, frame, images = clean
    config = VerifyConfig(expand_margin=None)
    m = Measurer(config)
    tex = acquire_texture(m, list(rig.cameras), [images[c] for c in rig.names], true_pose(), ROOT)
    P, X, k = hypotheses(n=12, seed=2)
    P[1], X[1] = true_pose(), ROOT + np.array([0.0, 0.0, 30.0])  # out of every view
    with_images = observe(frame, 0, rig, config, images)
    shape_only = score(m.measure(with_images, P, X), LIK)
    textured = Likelihoods(LIK.shape, LIK.parts, Gamma(8.0, 0.01))
    # without a texture model, or without a texture gamma, or without images: the shape term alone
    for d, lik in (
        (m.measure(with_images, P, X), textured),
        (m.measure(with_images, P, X, tex), LIK),
        (m.measure(observe(frame, 0, rig, config), P, X, tex), textured),
    ):
        total, parts = score(d, lik)
        np.testing.assert_array_equal(total, shape_only[0])
        np.testing.assert_array_equal(parts, shape_only[1])
    # with all three, every hypothesis has a texture term over the same views (the one out of view too)
    d = m.measure(with_images, P, X, tex)
    total, _ = score(d, textured)
    expected = shape_only[0] + textured.texture.summed(3).log_likelihood(d.texture.sum(axis=1))
    np.testing.assert_allclose(total, expected)
    assert np.all(np.isfinite(total)) and int(np.argmax(total)) == k
    with pytest.raises(ValueError, match="no texture distribution"):
        LIK.texture_log_likelihood(1.0, 3)
