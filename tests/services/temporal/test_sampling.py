"""Predictions from a track's N best trajectories: the batch Kalman filter and the drawn roots."""

from __future__ import annotations

import numpy as np
import pytest

from services.io.motion_model import load_motion_model
from services.temporal.config import TemporalConfig
from services.temporal.kalman import predictive_position
from services.temporal.sampling import kalman_predict_batch, predict
from services.temporal.trellis import Nodes, extend


def test_the_batch_filter_equals_the_reference_filter_per_trajectory():
    rng = np.random.default_rng(3)
    K, T = 5, 12
    t = np.arange(T) / 20.0
    Z = np.stack([np.outer(np.ones(K), 0.8 * t), np.outer(np.ones(K), -0.3 * t), np.full((K, T), 1.2)], axis=2)
    Z = Z + rng.normal(0, 0.03, Z.shape)
    Z[:, 4] = np.nan  # a frame without a node (the same for every trajectory)
    mean, var = kalman_predict_batch(Z, 0.05, np.array([0.43, 0.83]), 0.04, steps=2)
    for k in range(K):
        m, P = predictive_position(Z[k], 0.05, np.array([0.43, 0.83]), 0.04, steps=2)
        assert mean[k] == pytest.approx(m, abs=1e-9)
        assert var[k] == pytest.approx(np.diag(P), rel=1e-9)
    with pytest.raises(ValueError, match="first position must be measured"):
        kalman_predict_batch(np.full((1, 3, 3), np.nan), 0.05, 0.4, 0.04)


def _track(config: TemporalConfig, n: int = 8):
    motion = load_motion_model()
    window = None
    for f in range(n):
        root = np.array([[0.04 * f, 0.0, 1.2]])
        pose = np.zeros((1, 13))
        pose[0, [3, 7]] = 0.5  # arms away from the body (hanging straight down, half the changes collide)
        nodes = Nodes(pose, root, np.zeros(1), np.zeros(1, dtype=bool))
        window = extend(window, 0, f, nodes, motion, config)
    return window, motion


def test_predictions_follow_the_trajectory_and_the_frame_s_own_detection():
    config = TemporalConfig(predictions=200, n_best=10, window=10)
    window, motion = _track(config)
    pred, counts = predict(window, 8, motion, config, np.random.default_rng(0), 20.0)
    assert counts.predicted == 200 and counts.kept == len(pred) > 150 and pred.predicted.all()
    assert np.mean(pred.roots[:, 0]) == pytest.approx(0.32, abs=0.03), "the walk continues"
    seen = np.array([0.50, 0.1, 1.2])  # the detection says the person is elsewhere
    pulled, _ = predict(window, 8, motion, config, np.random.default_rng(0), 20.0, observed_root=seen)
    # the predictions' own spread is a few cm, the detection's 7 cm: it pulls them part of the way
    assert np.linalg.norm(pulled.roots.mean(axis=0) - seen) < np.linalg.norm(pred.roots.mean(axis=0) - seen) - 0.02
    sure = TemporalConfig(predictions=200, n_best=10, window=10, detection_root_std_m=0.001)
    exact, _ = predict(window, 8, motion, sure, np.random.default_rng(0), 20.0, observed_root=seen)
    assert exact.roots.mean(axis=0) == pytest.approx(seen, abs=0.002), "a sure detection decides the root"
    again, _ = predict(window, 8, motion, config, np.random.default_rng(0), 20.0, observed_root=seen)
    assert np.array_equal(again.poses, pulled.poses) and np.array_equal(again.roots, pulled.roots), "seeded"
