import numpy as np
import pytest
from scipy import ndimage

from services.hypotheses.chamfer import (
    best_in_window,
    distance_transform,
    leader_clusters_bounded,
    leader_clusters_bounded_reference,
    pairwise_q,
    quantised_dts,
    quantised_dts_reference,
    score_pairs,
    score_pairs_reference,
    symmetric_reference,
)


def _templates(rng, n, size=12, count=(5, 40)):
    lens = rng.integers(*count, size=n)
    ptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    pts = rng.integers(-size, size + 1, size=(ptr[-1], 2)).astype(np.int16)
    return ptr, pts


def test_distance_transform_is_the_exact_euclidean_distance(rng):
    edges = rng.random((40, 50)) < 0.02
    expected = ndimage.distance_transform_edt(~edges)
    assert np.allclose(distance_transform(edges), expected, atol=1e-3)
    assert np.all(distance_transform(np.zeros((4, 3), bool)) == np.float32(5.0))


def test_score_pairs_matches_the_numpy_reference_and_early_termination(rng):
    dt = (rng.random((30, 40)) * 12).astype(np.float32)
    ptr, pts = _templates(rng, 15)
    k = 200
    tpl = rng.integers(0, 15, size=k)
    xs, ys = rng.integers(-5, 45, size=k), rng.integers(-5, 35, size=k)
    ref = score_pairs_reference(dt, ptr, pts, tpl, xs, ys, tau=8.0)
    assert np.allclose(score_pairs(dt, ptr, pts, tpl, xs, ys, tau=8.0), ref)
    limited = score_pairs(dt, ptr, pts, tpl, xs, ys, tau=8.0, limit=5.0)
    below = ref <= 5.0
    assert below.any() and (~below).any()
    assert np.allclose(limited[below], ref[below]) and np.all(np.isinf(limited[~below]))


def test_best_in_window_is_the_exhaustive_minimum(rng):
    dt = (rng.random((30, 30)) * 10).astype(np.float32)
    ptr, pts = _templates(rng, 6, size=6)
    tpl = np.arange(6)
    best, bx, by = best_in_window(dt, ptr, pts, tpl, (10, 18, 9, 20), tau=6.0)
    for t in tpl:
        xs, ys = np.meshgrid(np.arange(10, 19), np.arange(9, 21))
        s = score_pairs_reference(dt, ptr, pts, np.full(xs.size, t), xs.ravel(), ys.ravel(), 6.0)
        assert best[t] == pytest.approx(s.min())
        i = int(np.argmin(s))
        assert (bx[t], by[t]) == (xs.ravel()[i], ys.ravel()[i])


def test_quantised_distance_images_match_opencv(rng):
    ptr, pts = _templates(rng, 8, size=15)
    ids = np.arange(8)
    a = quantised_dts(ptr, pts, ids, 20, 18, 41, 37, 8.0)
    b = quantised_dts_reference(ptr, pts, ids, 20, 18, 41, 37, 8.0)
    assert a.shape == (8, 37, 41) and a.max() == 128
    assert np.abs(a.astype(int) - b).max() <= 1


def test_symmetric_distance_and_leader_clustering_agree_with_references(rng):
    ptr, pts = _templates(rng, 30, size=10, count=(20, 40))
    ids = np.arange(30)
    dts = quantised_dts(ptr, pts, ids, 15, 15, 31, 31, 8.0)
    D = pairwise_q(dts, ptr, pts, ids, 15, 15)
    assert np.allclose(D, D.T) and np.all(np.diag(D) == 0)
    for i, j in ((0, 1), (3, 17), (29, 5)):
        assert D[i, j] == pytest.approx(symmetric_reference(ptr, pts, i, j, 15, 15, 31, 31, 8.0), abs=1 / 16)
    knn = np.argsort(D, axis=1)[:, :6]
    tau = float(np.quantile(D[D > 0], 0.2))
    zero = np.zeros(30)
    got, _ = leader_clusters_bounded(ids, knn, dts, ptr, pts, 15, 15, tau, zero, 2 * tau)
    ref, _ = leader_clusters_bounded_reference(ids, knn, dts, ptr, pts, 15, 15, tau, zero, 2 * tau)
    assert np.array_equal(got, ref)
    leaders = np.unique(got)
    assert 1 < len(leaders) < 30
    assert all(D[i, got[i]] <= tau for i in ids)


def test_bounded_leader_clustering_agrees_with_its_reference_and_with_plain_clustering(rng):
    ptr, pts = _templates(rng, 30, size=10, count=(20, 40))
    ids = np.arange(30)
    dts = quantised_dts(ptr, pts, ids, 15, 15, 31, 31, 8.0)
    D = pairwise_q(dts, ptr, pts, ids, 15, 15)
    knn = np.argsort(D, axis=1)[:, :6]
    tau = float(np.quantile(D[D > 0], 0.2))
    # items with no members yet (radius 0) and the flat merge's bound: plain clustering, tau alone decides
    got, r = leader_clusters_bounded(ids, knn, dts, ptr, pts, 15, 15, tau, np.zeros(30), 2 * tau)
    plain = got
    assert all(D[i, got[i]] <= tau for i in ids)
    assert np.allclose(r, [max([D[i, j] for j in ids if got[j] == i and j != i], default=0.0) for i in ids])
    # items standing for groups: the bound keeps the sum of hops below max_radius, so fewer merge
    radius = rng.uniform(0, tau, 30)
    got, r = leader_clusters_bounded(ids, knn, dts, ptr, pts, 15, 15, tau, radius, 1.2 * tau)
    ref, r_ref = leader_clusters_bounded_reference(ids, knn, dts, ptr, pts, 15, 15, tau, radius, 1.2 * tau)
    assert np.array_equal(got, ref) and np.allclose(r, r_ref)
    assert len(np.unique(got)) > len(np.unique(plain))
    for j in ids:
        i = got[j]
        if i != j:
            assert D[i, j] <= tau and D[i, j] + radius[j] <= 1.2 * tau + 1e-9 and r[i] >= D[i, j] + radius[j] - 1e-9


def test_the_public_kernels_refuse_indices_they_would_read_out_of_bounds(rng):
    from services.hypotheses.chamfer import row_q, symmetric_q

    ptr, pts = _templates(rng, 5)
    dt = np.zeros((20, 20), np.float32)
    one = np.zeros(1, np.int64)
    with pytest.raises(ValueError, match=r"tpl must name templates 0\.\.4, got values 5\.\.5"):
        score_pairs(dt, ptr, pts, np.array([5]), one, one, 8.0)
    bad = ptr.copy()
    bad[3] = len(pts) + 10
    with pytest.raises(ValueError, match="non-decreasing offsets into the"):
        score_pairs(dt, bad, pts, np.array([2]), one, one, 8.0)
    with pytest.raises(ValueError, match="tpl must be a 1-D integer array"):
        score_pairs(dt, ptr, pts, np.array([0.0]), one, one, 8.0)
    with pytest.raises(ValueError, match="tpl, xs and ys must have the same length"):
        score_pairs(dt, ptr, pts, np.array([0, 1]), one, one, 8.0)
    with pytest.raises(ValueError, match=r"pts \(template points\) must be an \(M, 2\) integer array"):
        score_pairs(dt, ptr, pts[:, :1], np.array([0]), one, one, 8.0)
    with pytest.raises(ValueError, match="dt must be a 2-D numeric image"):
        score_pairs(dt[0], ptr, pts, np.array([0]), one, one, 8.0)
    with pytest.raises(ValueError, match=r"tpl must name templates 0\.\.4"):
        best_in_window(dt, ptr, pts, np.array([-1]), (0, 1, 0, 1), 8.0)
    with pytest.raises(ValueError, match=r"ids must name templates 0\.\.4"):
        quantised_dts(ptr, pts, np.array([7]), 10, 10, 21, 21, 8.0)
    dts = quantised_dts(ptr, pts, np.arange(5), 10, 10, 21, 21, 8.0)
    with pytest.raises(ValueError, match="dts holds 5 distance images, 6 are needed"):
        pairwise_q(dts, ptr, pts, np.array([0, 1, 2, 3, 4, 0]), 10, 10)
    with pytest.raises(ValueError, match="dts must be"):
        pairwise_q(dts.astype(np.float32), ptr, pts, np.arange(5), 10, 10)
    with pytest.raises(ValueError, match="a must index ids"):
        row_q(dts, ptr, pts, np.arange(5), 5, 10, 10)
    with pytest.raises(ValueError, match="di and dj must index the 5 distance images"):
        symmetric_q(dts, ptr, pts, 0, 1, 0, 9, 10, 10)
    knn = np.zeros((5, 2), np.int64)
    with pytest.raises(ValueError, match=r"order must be a permutation of 0\.\.4"):
        leader_clusters_bounded(np.array([0, 0, 1, 2, 3]), knn, dts, ptr, pts, 10, 10, 1.0, np.zeros(5), 2.0)
    with pytest.raises(ValueError, match=r"knn must be \(5, k\) with values in -1\.\.4"):
        leader_clusters_bounded(np.arange(5), knn + 5, dts, ptr, pts, 10, 10, 1.0, np.zeros(5), 2.0)
    with pytest.raises(ValueError, match=r"radius must be \(5,\)"):
        leader_clusters_bounded(np.arange(5), knn, dts, ptr, pts, 10, 10, 1.0, np.zeros(4), 2.0)
    with pytest.raises(ValueError, match="dts holds 4 distance images, 5 are needed"):
        leader_clusters_bounded(np.arange(5), knn, dts[:4], ptr, pts, 10, 10, 1.0, np.zeros(5), 2.0)
