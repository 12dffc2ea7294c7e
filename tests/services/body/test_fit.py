import numpy as np
import pytest

from services.body.fit import fit_pose
from services.body.model import DEFAULT_BODY, DEFAULT_LIMITS, forward_kinematics, wrap_angle


def _poses(rng, n, margin=0.1):
    lo, hi = DEFAULT_LIMITS[:, 0] + margin, DEFAULT_LIMITS[:, 1] - margin
    return rng.uniform(lo, hi, (n, 13))


def test_a_pose_within_the_limits_is_recovered_exactly():
    rng = np.random.default_rng(4)
    poses = _poses(rng, 6)
    roots = rng.uniform(-1.0, 1.0, (6, 3))
    joints = forward_kinematics(poses, roots, DEFAULT_BODY)
    start = poses + rng.normal(0.0, 0.1, poses.shape)
    fit = fit_pose(joints, DEFAULT_BODY, start, roots + 0.05)
    assert fit.errors.max() < 1e-6
    np.testing.assert_allclose(forward_kinematics(fit.poses, fit.roots, DEFAULT_BODY), joints, atol=1e-6)
    np.testing.assert_allclose(fit.roots, roots, atol=1e-5)
    np.testing.assert_allclose(wrap_angle(fit.poses[:, 0] - poses[:, 0]), 0.0, atol=1e-5)


def test_joints_beyond_the_limits_get_the_nearest_pose_within_them():
    rng = np.random.default_rng(5)
    pose = _poses(rng, 1)
    pose[0, 6] = np.deg2rad(150.0)
    bent = pose.copy()
    bent[0, 6] = np.deg2rad(175.0)  # the elbow folded past its limit
    joints = forward_kinematics(bent, np.zeros((1, 3)), DEFAULT_BODY)
    fit = fit_pose(joints, DEFAULT_BODY, bent, np.zeros((1, 3)))
    assert np.all(fit.poses[0, 1:] >= DEFAULT_LIMITS[1:, 0] - 1e-12)
    assert np.all(fit.poses[0, 1:] <= DEFAULT_LIMITS[1:, 1] + 1e-12)

    # not exact, and at least as close in the least-squares sense as the pose stopped at the limit
    def squares(p, r):
        return float(np.sum((forward_kinematics(p, r, DEFAULT_BODY) - joints) ** 2))

    assert fit.errors[0] > 1e-3
    assert squares(fit.poses, fit.roots) <= squares(pose, np.zeros((1, 3))) + 1e-12


def test_inputs_are_checked():
    with pytest.raises(ValueError, match=r"expected joints \(N, 8, 3\)"):
        fit_pose(np.zeros((2, 7, 3)), DEFAULT_BODY, np.zeros((2, 13)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        fit_pose(np.full((1, 8, 3), np.nan), DEFAULT_BODY, np.zeros((1, 13)), np.zeros((1, 3)))
