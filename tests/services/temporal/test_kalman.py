"""The constant-velocity root filter: pure functions against the class, a hand computation, and exact
Gaussian conditioning of the whole trajectory as an independent reference."""

from __future__ import annotations

import numpy as np
import pytest

from services.temporal.kalman import (
    RootKalman,
    constant_velocity_model,
    fit_process_std,
    initial_state,
    kalman_filter,
    predict,
    prediction_check,
    predictive_position,
    sample_positions,
)

DT = 0.05
Q_STD = (0.4, 0.8)
R_STD = 0.04


def _walk(rng: np.random.Generator, T: int = 30) -> np.ndarray:
    t = np.arange(T) * DT
    truth = np.stack([1.2 * t, 0.3 * t, 1.0 + 0.02 * np.sin(8 * t)], axis=1)
    return truth + rng.normal(scale=R_STD, size=truth.shape)


def test_pure_filter_and_class_agree_with_gaps(rng):
    Z = _walk(rng)
    Z[10:13] = np.nan
    means, covs = kalman_filter(Z, DT, Q_STD, R_STD)
    k = RootKalman(DT, Q_STD, R_STD)
    for t, z in enumerate(Z):
        k.update(None if np.isnan(z[0]) else z)
        np.testing.assert_allclose(k.mean, means[t], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(k.cov, covs[t], rtol=1e-12, atol=1e-16)
    m, P = predictive_position(Z, DT, Q_STD, R_STD, steps=2)
    km, kP = k.predictive(2)
    np.testing.assert_allclose(km, m)
    np.testing.assert_allclose(kP, P)
    a = sample_positions(np.random.default_rng(3), m, P, 5)
    np.testing.assert_array_equal(k.sample(np.random.default_rng(3), 5, steps=2), a)


def test_one_prediction_by_hand():
    m0, P0 = initial_state(np.array([1.0, 2.0, 3.0]), R_STD, 1.0)
    m, P = predict(m0, P0, DT, 0.5)
    q = 0.25
    assert P[0, 0] == pytest.approx(R_STD**2 + DT**2 * 1.0 + q * DT**3 / 3)
    assert P[0, 3] == pytest.approx(DT * 1.0 + q * DT**2 / 2)
    assert P[3, 3] == pytest.approx(1.0 + q * DT)
    assert P[0, 1] == 0.0
    np.testing.assert_allclose(m, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    # one update of the scalar position with gain K = P / (P + r^2)
    means, covs = kalman_filter(np.array([[1.0, 2.0, 3.0], [1.1, 2.0, 3.0]]), DT, 0.5, R_STD)
    K = P[0, 0] / (P[0, 0] + R_STD**2)
    assert means[1, 0] == pytest.approx(1.0 + K * 0.1)
    assert means[1, 3] == pytest.approx(P[3, 0] / (P[0, 0] + R_STD**2) * 0.1)
    assert covs[1, 0, 0] == pytest.approx((1 - K) * P[0, 0])


def _conditioned_reference(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The last state's posterior by conditioning the joint Gaussian of all states and measurements."""
    F, Q, H, R = constant_velocity_model(DT, Q_STD, R_STD)
    m0, P0 = initial_state(Z[0], R_STD)
    T = Z.shape[0]
    mean = np.zeros(6 * T)
    cov = np.zeros((6 * T, 6 * T))
    mean[:6], cov[:6, :6] = m0, P0
    for t in range(1, T):
        mean[6 * t : 6 * t + 6] = F @ mean[6 * t - 6 : 6 * t]
        cov[6 * t : 6 * t + 6, 6 * t : 6 * t + 6] = F @ cov[6 * t - 6 : 6 * t, 6 * t - 6 : 6 * t] @ F.T + Q
        for s in range(t):
            c = F @ cov[6 * t - 6 : 6 * t, 6 * s : 6 * s + 6]
            cov[6 * t : 6 * t + 6, 6 * s : 6 * s + 6] = c
            cov[6 * s : 6 * s + 6, 6 * t : 6 * t + 6] = c.T
    measured = [t for t in range(1, T) if not np.isnan(Z[t, 0])]
    Hb = np.zeros((3 * len(measured), 6 * T))
    for k, t in enumerate(measured):
        Hb[3 * k : 3 * k + 3, 6 * t : 6 * t + 6] = H
    y = np.concatenate([Z[t] for t in measured])
    S = Hb @ cov @ Hb.T + np.kron(np.eye(len(measured)), R)
    G = cov @ Hb.T @ np.linalg.inv(S)
    post_m = mean + G @ (y - Hb @ mean)
    post_c = cov - G @ Hb @ cov
    return post_m[-6:], post_c[-6:, -6:]


def test_filter_equals_exact_conditioning_of_the_trajectory(rng):
    Z = _walk(rng, 12)
    Z[5] = np.nan
    means, covs = kalman_filter(Z, DT, Q_STD, R_STD)
    ref_m, ref_c = _conditioned_reference(Z)
    np.testing.assert_allclose(means[-1], ref_m, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(covs[-1], ref_c, rtol=1e-6, atol=1e-10)


def test_predicted_positions_follow_a_steady_walk_and_are_seeded():
    T = 40
    truth = np.stack([1.3 * np.arange(T) * DT, np.full(T, 0.5), np.full(T, 1.1)], axis=1)
    m, P = predictive_position(truth, DT, Q_STD, R_STD)
    np.testing.assert_allclose(m, [1.3 * T * DT, 0.5, 1.1], atol=1e-3)
    draws = sample_positions(np.random.default_rng(1), m, P, 20000)
    np.testing.assert_array_equal(draws, sample_positions(np.random.default_rng(1), m, P, 20000))
    np.testing.assert_allclose(draws.mean(axis=0), m, atol=4 * np.sqrt(P.diagonal().max() / 20000))
    np.testing.assert_allclose(np.cov(draws.T), P, atol=0.03 * P.max())


def _simulated(rng: np.random.Generator, n: int, T: int) -> list[np.ndarray]:
    F, Q, _, _ = constant_velocity_model(DT, (0.5, 1.2))
    L = np.linalg.cholesky(Q)
    trajectories = []
    for _ in range(n):
        x = np.zeros(6)
        x[3:] = rng.normal(size=3)
        states = []
        for _ in range(T):
            x = F @ x + L @ rng.standard_normal(6)
            states.append(x[:3].copy())
        trajectories.append(np.array(states))
    return trajectories


def test_fit_process_std_recovers_the_simulated_noise():
    trajectories = _simulated(np.random.default_rng(5), 40, 300)
    np.testing.assert_allclose(fit_process_std(trajectories, DT), [0.5, 1.2], rtol=0.03)


def test_prediction_check_is_calibrated_on_trajectories_of_the_model():
    trajectories = _simulated(np.random.default_rng(6), 30, 120)
    right = prediction_check(trajectories, DT, (0.5, 1.2), R_STD, np.random.default_rng(0))
    assert right["predictions"] == 30 * 109
    assert right["mean_d2"] == pytest.approx(3.0, rel=0.06) and right["within_95"] == pytest.approx(0.95, abs=0.01)
    low = prediction_check(trajectories, DT, (0.05, 0.12), R_STD, np.random.default_rng(0))
    assert low["mean_d2"] > 4.0 and low["within_95"] < 0.9


def test_inputs_are_checked():
    with pytest.raises(ValueError, match="positions must have shape"):
        kalman_filter(np.zeros((4, 2)), DT, 0.5)
    with pytest.raises(ValueError, match="first position must be measured"):
        kalman_filter(np.array([[np.nan] * 3, [0.0, 0, 0]]), DT, 0.5)
    with pytest.raises(ValueError, match="process_std must be positive"):
        constant_velocity_model(DT, -1.0)
    with pytest.raises(ValueError, match="dt must be a positive interval"):
        RootKalman(0.0, 0.5)
    with pytest.raises(ValueError, match="needs a measured position"):
        RootKalman(DT, 0.5).update(None)
