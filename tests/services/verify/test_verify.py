import numpy as np
import pytest

from services.body.model import forward_kinematics
from services.verify import GROUPS, Gamma, Likelihoods, Measurer, VerifyConfig, leader_clusters, observe, verify
from services.verify.fit import ClusterRecord, clustered_outcome, cross_validate_margin, margin_figures
from tests.services.verify.conftest import ROOT, true_pose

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
