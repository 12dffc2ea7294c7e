"""The motion model of Eq. 10: maximum-likelihood fit, densities against SciPy, the heading wrap, the
frame-rate law, storage and the packaged fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from services.io.motion_model import load_motion_model
from services.motion.track import BodyMotion
from services.scene.synth import DEFAULT_FPS, read_split
from services.temporal.motion import (
    GROUPS,
    Gaussian,
    MotionModel,
    _combine,
    combine_reference,
    fit_deltas,
    fit_fps_exponents,
    fit_motion_model,
    motion_deltas,
    wrap_delta,
)

TORSO, HEAD, LARM, RARM = [0, 1, 2], [11, 12], [3, 4, 5, 6], [7, 8, 9, 10]


def _random_cov(rng: np.random.Generator, k: int, scale: float) -> np.ndarray:
    A = rng.normal(size=(k, k)) * scale
    return A @ A.T + np.eye(k) * scale**2


@pytest.fixture
def model(rng) -> MotionModel:
    groups = {
        "root": Gaussian(np.array([0.0, 0.0, 0.002]), np.diag([0.03**2, 0.03**2, 0.01**2])),
        "torso": Gaussian(np.array([0.01, -0.002, 0.001]), _random_cov(rng, 3, 0.04)),
        "head": Gaussian(np.array([0.003, 0.0]), _random_cov(rng, 2, 0.03)),
        "arm": Gaussian(np.array([0.002, -0.001, 0.0, 0.004]), _random_cov(rng, 4, 0.06)),
    }
    return MotionModel(20.0, groups, exponents={"root": 1.9, "torso": 1.8, "head": 1.7, "arm": 1.6})


def _brute_force(m: MotionModel, Pa, Xa, Pb, Xb) -> np.ndarray:
    g = m.groups
    out = np.zeros((len(Pa), len(Pb)))
    for i in range(len(Pa)):
        for j in range(len(Pb)):
            d = Pb[j] - Pa[i]
            d[0] = np.angle(np.exp(1j * d[0]))  # the wrapped heading change, computed another way
            out[i, j] = (
                multivariate_normal.logpdf(Xb[j] - Xa[i], g["root"].mean, g["root"].cov)
                + multivariate_normal.logpdf(d[TORSO], g["torso"].mean, g["torso"].cov)
                + multivariate_normal.logpdf(d[HEAD], g["head"].mean, g["head"].cov)
                + multivariate_normal.logpdf(d[LARM], g["arm"].mean, g["arm"].cov)
                + multivariate_normal.logpdf(d[RARM], g["arm"].mean, g["arm"].cov)
            )
    return out


def _pairs(rng, A=6, B=5):
    Pa = rng.normal(scale=0.5, size=(A, 13))
    Pa[:, 0] = rng.uniform(-np.pi, np.pi, A)
    Pa[0, 0], Pa[1, 0] = np.deg2rad(179.0), np.deg2rad(-179.5)  # pairs across the wrap
    Pb = Pa[rng.integers(0, A, B)] + rng.normal(scale=0.05, size=(B, 13))
    Pb[:, 0] = wrap_delta(Pb[:, 0])
    Xa = rng.normal(size=(A, 3))
    Xb = Xa[rng.integers(0, A, B)] + rng.normal(scale=0.03, size=(B, 3))
    return Pa, Xa, Pb, Xb


def test_transition_log_prob_equals_scipy_brute_force(model, rng):
    Pa, Xa, Pb, Xb = _pairs(rng)
    got = model.transition_log_prob(Pa, Xa, Pb, Xb)
    assert got.shape == (6, 5)
    np.testing.assert_allclose(got, _brute_force(model, Pa, Xa, Pb, Xb), rtol=1e-9, atol=1e-8)


def test_gaps_and_other_frame_rates_use_the_scaled_model(model, rng):
    Pa, Xa, Pb, Xb = _pairs(rng)
    two = model.transition_log_prob(Pa, Xa, Pb, Xb, frames_apart=2)
    np.testing.assert_allclose(two, _brute_force(model.at_fps(10.0), Pa, Xa, Pb, Xb), rtol=1e-9, atol=1e-8)
    at40 = model.transition_log_prob(Pa, Xa, Pb, Xb, frames_apart=3, fps=40.0)
    np.testing.assert_allclose(at40, _brute_force(model.at_fps(40.0 / 3), Pa, Xa, Pb, Xb), rtol=1e-9, atol=1e-8)


def test_delta_log_prob_is_the_diagonal_of_the_pairwise_density(model, rng):
    Pa, Xa, Pb, Xb = _pairs(rng, 5, 5)
    full = model.transition_log_prob(Pa, Xa, Pb, Xb)
    np.testing.assert_allclose(model.delta_log_prob(Pb - Pa, Xb - Xa), np.diag(full), rtol=1e-9, atol=1e-8)


def test_compiled_combination_equals_the_numpy_reference(rng):
    A, B = 7, 9
    args = (
        rng.normal(size=(A, B)),
        rng.uniform(0, 5, A),
        rng.uniform(0, 5, B),
        rng.normal(size=A),
        rng.normal(size=B),
        rng.uniform(-4, 4, A),
        rng.uniform(-4, 4, B),
        0.01,
        0.02,
        0.3,
        -4.0,
    )
    np.testing.assert_allclose(_combine(*args), combine_reference(*args), rtol=1e-12, atol=1e-12)


def test_heading_change_wraps_to_minus_pi_exclusive_pi_inclusive(model):
    assert wrap_delta(np.pi) == pytest.approx(np.pi)
    assert wrap_delta(-np.pi) == pytest.approx(np.pi)
    np.testing.assert_allclose(wrap_delta(np.deg2rad([358.0, -358.0, 90.0])), np.deg2rad([-2.0, 2.0, 90.0]))
    pose = np.zeros((1, 13))
    across_a, across_b = pose.copy(), pose.copy()
    across_a[0, 0], across_b[0, 0] = np.deg2rad(179.0), np.deg2rad(-179.0)
    plain_b = pose.copy()
    plain_b[0, 0] = np.deg2rad(2.0)
    root = np.zeros((1, 3))
    a = model.transition_log_prob(across_a, root, across_b, root)
    b = model.transition_log_prob(pose, root, plain_b, root)
    assert a[0, 0] == pytest.approx(b[0, 0], abs=1e-9)
    d, _ = motion_deltas(np.vstack([across_a, across_b]), np.zeros((2, 3)))
    assert d[0, 0] == pytest.approx(np.deg2rad(2.0))


def test_maximum_likelihood_fit_recovers_known_gaussians(model, rng):
    n = 40000
    g = model.groups
    D = np.zeros((n, 13))
    D[:, TORSO] = rng.multivariate_normal(g["torso"].mean, g["torso"].cov, n)
    D[:, HEAD] = rng.multivariate_normal(g["head"].mean, g["head"].cov, n)
    D[:, LARM] = rng.multivariate_normal(g["arm"].mean, g["arm"].cov, n)
    D[:, RARM] = rng.multivariate_normal(g["arm"].mean, g["arm"].cov, n)
    R = rng.multivariate_normal(g["root"].mean, g["root"].cov, n)
    D[:5, 0] += 2 * np.pi  # unwrapped heading changes are wrapped before fitting
    fit = fit_deltas(D, R, 20.0)
    for name in ("torso", "head", "arm"):
        np.testing.assert_allclose(fit.groups[name].mean, g[name].mean, atol=4 * g[name].std.max() / np.sqrt(n))
        np.testing.assert_allclose(fit.groups[name].cov, g[name].cov, atol=0.04 * g[name].cov.max())
    np.testing.assert_allclose(fit.groups["root"].cov, g["root"].cov, rtol=0.03, atol=1e-7)
    assert fit.groups["root"].mean[:2].tolist() == [0.0, 0.0]
    # exactly the sample moments (biased covariance), arms pooled
    Dw = D.copy()
    Dw[:, 0] = wrap_delta(Dw[:, 0])
    np.testing.assert_allclose(fit.groups["torso"].cov, np.cov(Dw[:, TORSO].T, bias=True), rtol=1e-10)
    arms = np.vstack([D[:, LARM], D[:, RARM]])
    np.testing.assert_allclose(fit.groups["arm"].mean, arms.mean(axis=0), rtol=1e-10)
    assert fit.groups["arm"].n == 2 * n
    h = np.mean(R[:, 0] ** 2 + R[:, 1] ** 2) / 2
    np.testing.assert_allclose(np.diag(fit.groups["root"].cov), [h, h, R[:, 2].var()], rtol=1e-10)


def _motion(angles: np.ndarray, fps: float) -> BodyMotion:
    n = angles.shape[0]
    rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    legs = np.zeros((n, 2, 3, 3))
    legs[..., 2] = -1.0
    return BodyMotion("m", fps, angles, np.zeros((n, 3)), rot, legs, np.zeros((n, 2)), 0.9)


def test_fit_motion_model_takes_motions_at_its_rate_only(rng):
    angles = np.cumsum(rng.normal(scale=0.01, size=(60, 13)), axis=0)
    roots = np.cumsum(rng.normal(scale=0.02, size=(60, 3)), axis=0)
    m = fit_motion_model([_motion(angles, 20.0)], 20.0, {"command": "test"}, roots=[roots])
    assert m.provenance["clips"] == ["m"] and m.provenance["frames"] == 60 and m.provenance["command"] == "test"
    d, r = motion_deltas(angles, roots)
    ref = fit_deltas(d, r, 20.0)
    np.testing.assert_allclose(m.groups["arm"].cov, ref.groups["arm"].cov)
    with pytest.raises(ValueError, match="at 30 fps, not 20: retarget or resample"):
        fit_motion_model([_motion(angles, 30.0)], 20.0, roots=[roots])


def test_at_fps_scales_covariance_by_the_stored_exponent(model):
    slow = model.at_fps(10.0)
    assert slow.fps == 10.0 and slow.provenance["rescaled"]["from_fps"] == 20.0
    for g in GROUPS:
        a = model.exponents[g]
        np.testing.assert_allclose(slow.groups[g].cov, model.groups[g].cov * 2.0**a)
        np.testing.assert_allclose(slow.groups[g].mean, model.groups[g].mean * 2.0)
    back = slow.at_fps(20.0)
    for g in GROUPS:
        np.testing.assert_allclose(back.groups[g].cov, model.groups[g].cov, rtol=1e-12)
    assert model.at_fps(20.0) is model
    with pytest.raises(ValueError, match="frames_apart must be a positive integer"):
        model.transition_log_prob(np.zeros(13), np.zeros(3), np.zeros(13), np.zeros(3), frames_apart=0)


def test_fps_exponents_are_recovered_from_models_following_a_power_law(model):
    alphas = {"root": 1.9, "torso": 1.5, "head": 1.0, "arm": 2.0}
    base = MotionModel(20.0, model.groups, exponents=alphas)
    models = [base.at_fps(r) for r in (5.0, 10.0, 20.0, 30.0)]
    exps, evidence = fit_fps_exponents(models, reference_fps=20.0)
    for g in GROUPS:
        assert exps[g] == pytest.approx(alphas[g], abs=1e-9)
        assert evidence["groups"][g]["max_relative_error"]["fitted"] < 1e-9
    assert evidence["groups"]["head"]["max_relative_error"]["random_walk"] < 1e-9
    assert evidence["groups"]["head"]["max_relative_error"]["constant_velocity"] > 0.3


def test_to_dict_round_trip_through_json(model, rng):
    Pa, Xa, Pb, Xb = _pairs(rng)
    doc = json.loads(json.dumps(model.to_dict()))
    back = MotionModel.from_dict(doc)
    assert back.fps == model.fps and back.exponents == model.exponents
    np.testing.assert_array_equal(back.root_process_std, model.root_process_std)
    np.testing.assert_array_equal(back.transition_log_prob(Pa, Xa, Pb, Xb), model.transition_log_prob(Pa, Xa, Pb, Xb))
    with pytest.raises(ValueError, match="not a motion model"):
        MotionModel.from_dict({"format": "posetrellis-likelihoods"})
    doc["groups"]["arm"]["cov"][0][0] = -1.0
    with pytest.raises(ValueError, match="positive definite"):
        MotionModel.from_dict(doc)


def test_sampled_deltas_follow_the_model_and_are_seeded(model):
    a = model.sample_deltas(np.random.default_rng(7), 30000)
    b = model.sample_deltas(np.random.default_rng(7), 30000)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (30000, 13) and np.all(np.abs(a[:, 0]) <= np.pi)
    for idx, g in ((LARM, "arm"), (RARM, "arm"), (HEAD, "head")):
        cov = model.groups[g].cov
        np.testing.assert_allclose(np.cov(a[:, idx].T), cov, atol=0.05 * cov.max())
    slow = model.sample_deltas(np.random.default_rng(7), 30000, fps=10.0)
    ratio = slow[:, LARM].std(axis=0) / a[:, LARM].std(axis=0)
    np.testing.assert_allclose(ratio, 2.0 ** (model.exponents["arm"] / 2), rtol=0.03)


def test_the_packaged_model_was_fitted_on_training_clips_only():
    m = load_motion_model()
    split = read_split()
    prov = m.provenance
    assert m.fps == DEFAULT_FPS
    assert set(prov["clips"]) == set(split["train"])
    assert not {c.split("/")[-1] for c in prov["clips"]} & {c.split("/")[-1] for c in split["benchmark"]}
    assert prov["frames"] > 1000 and prov["command"].startswith("posetrellis fit motion")
    assert prov["date"] and set(prov["fps_study"]["groups"]) == set(GROUPS)
    stds = m.summary()
    assert 0.005 < stds["root"][0] < 0.2 and 0.1 < stds["arm"][0] < 20.0
    assert all(1.0 <= m.exponents[g] <= 2.2 for g in GROUPS)


def test_the_body_frame_root_term_replaces_the_isotropic_horizontal_one(model, rng):
    from dataclasses import replace

    body = Gaussian(np.array([0.03, 0.001]), np.array([[0.04**2, 0.0001], [0.0001, 0.01**2]]))
    m = replace(model, root_body=body)
    Pa, Xa, _, Xb = _pairs(rng)
    got = m.body_frame_log_ratio(Pa, Xa, Xb)
    h = m.groups["root"].cov[0, 0]
    for i in range(len(Pa)):
        c, s = np.cos(Pa[i, 0]), np.sin(Pa[i, 0])
        for j in range(len(Xb)):
            d = Xb[j, :2] - Xa[i, :2]
            local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
            want = multivariate_normal.logpdf(local, body.mean, body.cov) - multivariate_normal.logpdf(
                d, np.zeros(2), h * np.eye(2)
            )
            assert got[i, j] == pytest.approx(want, abs=1e-9)
    # a step forwards beats the same step backwards, which is what tells a turned pose apart
    forward = np.array([[0.0, 0.0, 0.0]])
    step = np.array([[0.03, 0.0, 0.0]])
    facing = np.zeros((1, 13))
    turned = facing.copy()
    turned[0, 0] = np.pi
    assert m.body_frame_log_ratio(facing, forward, step)[0, 0] > m.body_frame_log_ratio(turned, forward, step)[0, 0] + 1
    assert np.all(model.body_frame_log_ratio(Pa, Xa, Xb) == 0.0), "no body-frame fit: no change"


def test_the_body_frame_fit_recovers_a_forward_walk(rng):
    n = 4000
    phi = rng.uniform(-np.pi, np.pi, n)
    fwd = 0.03 + 0.01 * rng.normal(size=n)
    lat = 0.004 * rng.normal(size=n)
    R = np.stack([np.cos(phi) * fwd - np.sin(phi) * lat, np.sin(phi) * fwd + np.cos(phi) * lat, np.zeros(n)], 1)
    R[:, 2] = 0.001 * rng.normal(size=n)
    D = 0.01 * rng.normal(size=(n, 13))
    m = fit_deltas(D, R, 20.0, headings=phi)
    assert m.root_body is not None
    assert m.root_body.mean == pytest.approx([0.03, 0.0], abs=1e-3)
    assert np.sqrt(np.diag(m.root_body.cov)) == pytest.approx([0.01, 0.004], rel=0.05)
    back = MotionModel.from_dict(json.loads(json.dumps(m.to_dict())))
    assert np.array_equal(back.root_body.mean, m.root_body.mean)
    assert m.scaled(2).root_body.mean == pytest.approx(2 * m.root_body.mean)
    assert load_motion_model().root_body is not None
