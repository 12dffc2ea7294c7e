"""Pose predictions of Eq. 11 respect the body's limits, anatomy and self-collision, and count what they drop."""

from __future__ import annotations

import numpy as np
import pytest

from services.body.model import (
    DEFAULT_BODY,
    DEFAULT_LIMITS,
    anatomically_plausible,
    self_collisions,
    within_limits,
)
from services.io.motion_model import load_motion_model
from services.temporal.predict import predict_poses, sample_pose_predictions


@pytest.fixture(scope="module")
def start_poses() -> np.ndarray:
    rng = np.random.default_rng(11)
    P = np.zeros((120, 13))
    P[:, 0] = rng.uniform(-np.pi, np.pi, 120)
    P[:, 3] = rng.uniform(0.1, 0.6, 120)  # arms a little away from the body
    P[:, 7] = rng.uniform(0.1, 0.6, 120)
    P[:, 6] = P[:, 10] = rng.uniform(0.0, 1.0, 120)
    P[:5, 6] = DEFAULT_LIMITS[6, 1]  # elbows at their limit: most predictions leave it
    return P


def test_kept_predictions_respect_limits_anatomy_and_collisions(start_poses):
    model = load_motion_model()
    for outside in ("clip", "drop"):
        out = sample_pose_predictions(np.random.default_rng(2), model, start_poses, frames_apart=4, outside=outside)
        assert out.n_in == 120 and out.poses.shape[0] + out.n_dropped == 120
        assert np.all(within_limits(out.poses)) and np.all(anatomically_plausible(out.poses))
        assert not np.any(self_collisions(out.poses))
        assert np.all((out.poses[:, 0] >= -np.pi) & (out.poses[:, 0] < np.pi))
        if outside == "clip":
            assert out.n_clipped >= 1 and out.n_outside == 0
        else:
            assert out.n_outside >= 1 and out.n_clipped == 0
        counts = out.counts()
        assert counts["kept"] + counts["dropped_outside_limits"] + counts["dropped_implausible"] == (
            120 - counts["dropped_colliding"]
        )


def test_clipping_and_dropping_by_hand():
    pose = np.zeros((3, 13))
    pose[:, 3] = pose[:, 7] = 0.3
    pose[0, 6] = DEFAULT_LIMITS[6, 1]
    delta = np.zeros((3, 13))
    delta[0, 6] = 0.1  # past the elbow limit
    delta[1, 0] = 2 * np.pi + 0.2  # the torso turn wraps, never clipped
    delta[2, 7] = -0.8  # right upper arm across the body's midline, not in front of it: implausible
    clipped = predict_poses(pose, delta)
    assert clipped.n_clipped == 1 and clipped.n_implausible == 1 and clipped.source.tolist() == [0, 1]
    assert clipped.poses[0, 6] == DEFAULT_LIMITS[6, 1]
    assert clipped.poses[1, 0] == pytest.approx(0.2)
    dropped = predict_poses(pose, delta, outside="drop")
    assert dropped.n_outside == 1 and dropped.source.tolist() == [1]
    assert not anatomically_plausible((pose + delta)[2:3], DEFAULT_BODY)[0]
    with pytest.raises(ValueError, match="outside must be one of clip, drop"):
        predict_poses(pose, delta, outside="wrap")
    with pytest.raises(ValueError, match="deltas must have the shape"):
        predict_poses(pose, delta[:2])


def test_seeded_predictions_are_deterministic(start_poses):
    model = load_motion_model()
    a = sample_pose_predictions(np.random.default_rng(9), model, start_poses)
    b = sample_pose_predictions(np.random.default_rng(9), model, start_poses)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.source, b.source)
    assert a.counts() == b.counts()
