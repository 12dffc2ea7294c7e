"""The particle filter's pieces against references: the schedule, weights, resampling, diffusion, a toy likelihood."""

from __future__ import annotations

import numpy as np
import pytest

from services.baselines.papf import (
    PARTITIONS,
    STATE_DIM,
    PapfConfig,
    ParticleFilter,
    anneal_beta,
    diffuse,
    estimate,
    initial_particles,
    papf_frame,
    partitions,
    resample,
    resample_reference,
    survival_rate,
    weights,
)
from services.io.motion_model import load_motion_model
from services.validation import ConfigError

MOTION = load_motion_model()


def test_the_partitions_cover_the_state_once_in_the_body_hierarchy_with_the_motion_models_covariances():
    dims = [d for _, ds in PARTITIONS for d in ds]
    assert sorted(dims) == list(range(STATE_DIM))
    assert [n for n, _ in PARTITIONS] == ["root_torso", "head", "left_arm", "right_arm"]
    parts = partitions(MOTION)
    g = MOTION.groups
    np.testing.assert_array_equal(parts[0].cov[:3, :3], g["root"].cov)
    np.testing.assert_array_equal(parts[0].cov[3:, 3:], g["torso"].cov)
    assert np.all(parts[0].cov[:3, 3:] == 0)
    np.testing.assert_array_equal(parts[1].cov, g["head"].cov)
    np.testing.assert_array_equal(parts[2].cov, g["arm"].cov)
    np.testing.assert_array_equal(parts[3].mean, g["arm"].mean)
    # two frames apart: two frames of per-frame diffusion, and the scale on the standard deviations
    three = partitions(MOTION, 3, scale=1.5)
    np.testing.assert_allclose(three[1].cov, g["head"].cov * 3 * 1.5**2)
    np.testing.assert_allclose(three[2].cov, g["arm"].cov * 3 * 1.5**2)
    np.testing.assert_allclose(three[0].mean[3:], g["torso"].mean * 3)
    # at another frame rate: the motion model's own law for one frame there
    np.testing.assert_allclose(partitions(MOTION, fps=10.0)[1].cov, MOTION.at_fps(10.0).groups["head"].cov)


def test_weights_are_normalised_powers_and_uniform_without_a_finite_likelihood():
    ll = np.array([-1.0, -2.0, -np.inf, -1.5])
    w = weights(ll, 2.0)
    ref = np.exp(2.0 * np.array([-1.0, -2.0, -1.5]))
    np.testing.assert_allclose(w[[0, 1, 3]], ref / ref.sum())
    assert w[2] == 0.0
    np.testing.assert_allclose(weights(ll, 0.0)[[0, 1, 3]], 1 / 3)
    np.testing.assert_allclose(weights(np.full(4, -np.inf), 1.0), 0.25)
    assert survival_rate(np.full(10, 0.1)) == pytest.approx(1.0)
    assert survival_rate(np.eye(10)[0]) == pytest.approx(0.1)


@pytest.mark.parametrize("rate", [0.2, 0.5, 0.8])
def test_the_annealing_beta_keeps_the_survival_rate(rate):
    rng = np.random.default_rng(1)
    ll = rng.normal(-20.0, 5.0, 200)
    beta = anneal_beta(ll, rate)
    assert survival_rate(weights(ll, beta)) == pytest.approx(rate, abs=1e-3)
    # the largest such beta: a little more and fewer particles survive
    assert survival_rate(weights(ll, beta * 1.01)) < rate
    # a likelihood ten times as sharp is annealed ten times as much
    assert anneal_beta(10 * ll, rate) == pytest.approx(beta / 10, rel=1e-3)
    # particles of equal likelihood: nothing to choose, the largest beta
    assert anneal_beta(np.zeros(10), rate) == 1e6


def test_systematic_resampling_matches_the_loop_and_takes_each_particle_floor_or_ceil_times():
    rng = np.random.default_rng(2)
    for seed in range(20):
        w = rng.dirichlet(np.full(50, 0.3))
        u = float(np.random.default_rng(seed).random())
        idx = resample(w, np.random.default_rng(seed))
        np.testing.assert_array_equal(idx, resample_reference(w, u))
        counts = np.bincount(idx, minlength=50)
        assert counts.sum() == 50
        assert np.all(counts >= np.floor(50 * w) - 1e-9) and np.all(counts <= np.ceil(50 * w) + 1e-9)
    with pytest.raises(ValueError, match="sum to 1"):
        resample(np.array([0.5, 0.6]), rng)


def test_diffusion_moves_only_its_partition_and_keeps_the_joint_limits():
    rng = np.random.default_rng(3)
    x = initial_particles(np.zeros(13), np.array([0.0, 0.0, 1.2]), 500)
    part = partitions(MOTION, scale=20.0)[2]  # the left arm, far too wide: the limits must hold
    y = diffuse(x, part, rng)
    moved = np.flatnonzero(np.any(y != x, axis=0))
    assert set(moved) <= set(part.dims) and len(moved) == 4
    from services.body.model import DEFAULT_LIMITS

    assert np.all(y[:, 3:7] >= DEFAULT_LIMITS[3:7, 0]) and np.all(y[:, 3:7] <= DEFAULT_LIMITS[3:7, 1])
    # the torso heading wraps instead of clipping
    t = diffuse(initial_particles(np.r_[np.pi - 1e-3, np.zeros(12)], np.zeros(3), 200), partitions(MOTION)[0], rng)
    assert np.all(np.abs(t[:, 0]) <= np.pi) and np.any(t[:, 0] < 0)


def test_the_estimate_is_the_weighted_mean_with_a_circular_heading():
    x = np.zeros((2, STATE_DIM))
    x[:, 0] = [np.pi - 0.1, -np.pi + 0.1]
    x[:, 13] = [1.0, 3.0]
    e = estimate(x, np.array([0.5, 0.5]))
    assert abs(abs(e[0]) - np.pi) < 1e-9 and e[13] == pytest.approx(2.0)


def _toy(mode: np.ndarray, std: np.ndarray):
    def log_likelihood(poses: np.ndarray, roots: np.ndarray) -> np.ndarray:
        z = (np.hstack([poses, roots]) - mode) / std
        return -0.5 * np.sum(z * z, axis=1)

    return log_likelihood


def test_on_a_toy_likelihood_the_cloud_concentrates_on_the_known_mode():
    mode = np.zeros(STATE_DIM)
    mode[[0, 3, 6, 7, 10, 11]] = [0.5, 0.6, 0.8, 0.4, 0.3, 0.2]
    mode[13:] = [0.5, -0.2, 1.2]
    std = np.r_[np.full(13, 0.05), np.full(3, 0.02)]
    start = mode + np.r_[np.full(13, 0.08), np.full(3, 0.05)]
    config = PapfConfig(particles=200)
    pf = ParticleFilter(initial_particles(start[:13], start[13:], 200), MOTION, config)
    rng = np.random.default_rng(4)
    first_error = None
    for _ in range(25):
        out = pf.step(_toy(mode, std), rng)
        first_error = np.abs(out.estimate - mode).max() if first_error is None else first_error
        # every layer keeps the survival rate (the adaptive schedule)
        np.testing.assert_allclose(out.survival, 0.5, atol=0.01)
        assert len(out.betas) == config.layers == 4
    err = np.abs(out.estimate - mode)
    # started 1.6 to 2.5 likelihood stds off in every dimension, it ends within one of the mode
    assert np.all(err < std), err / std
    assert err.max() < first_error
    # the cloud itself sits on the mode, not only its mean
    spread = np.abs(pf.particles - mode)
    assert np.median(spread[:, :13]) < 0.04 and np.median(spread[:, 13:]) < 0.03


def test_the_class_agrees_with_the_pure_function_and_the_same_generator_gives_the_same_particles():
    mode = np.zeros(STATE_DIM)
    mode[13:] = [0.0, 0.0, 1.2]
    ll = _toy(mode, np.full(STATE_DIM, 0.1))
    config = PapfConfig(particles=50, layers_per_partition=2)
    x0 = initial_particles(np.zeros(13), mode[13:], 50)
    a = papf_frame(x0, ll, partitions(MOTION), config, np.random.default_rng(5))
    pf = ParticleFilter(x0, MOTION, config)
    b = pf.step(ll, np.random.default_rng(5))
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.estimate, b.estimate)
    np.testing.assert_array_equal(pf.particles, a.particles)
    assert len(a.betas) == 8


def test_the_configuration_names_a_bad_field():
    with pytest.raises(ConfigError, match=r"papf\.survival_rate"):
        PapfConfig(survival_rate=1.0)
    with pytest.raises(ConfigError, match=r"papf\.particles"):
        PapfConfig.from_dict({"particles": 1})
    assert PapfConfig.from_dict(PapfConfig().to_dict()) == PapfConfig()
