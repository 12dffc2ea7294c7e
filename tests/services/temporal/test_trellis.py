"""The trellis's transitions between hypotheses: per-component hypothesis errors (measured on train)."""

from __future__ import annotations

import numpy as np
import pytest

from services.io.motion_model import load_motion_model
from services.temporal.config import TemporalConfig
from services.temporal.diagnose import best_path
from services.temporal.trellis import Nodes, between_hypotheses, hypothesis_angle_variances

FPS = 20.0
T = 30


def _track(rng):
    """Per frame two kinds of hypotheses of one slowly moving person, as the verification gives them:

    - near the truth, with the errors the library's discretisation gives (small in the torso's bend,
      large in the upper arms' twist and the elbows, which the images hardly see), and the better
      log-likelihood;
    - a smooth trajectory 35 degrees off in both shoulders' abduction (a visible error: the images
      score it 1 nat worse a frame) without any jitter.
    """
    t = np.arange(T) / FPS
    truth = np.zeros((T, 13))
    truth[:, 0] = 0.3 * t
    truth[:, 3] = truth[:, 7] = 0.4 + 0.2 * np.sin(2 * t)
    truth[:, 6] = truth[:, 10] = 0.6
    roots = np.array([0.0, 0.0, 1.3]) + np.outer(t, [0.5, 0.0, 0.0])
    jitter = np.deg2rad(np.array([3, 1, 1, 8, 8, 40, 30, 8, 8, 40, 30, 2, 8], dtype=float))
    frames, nodes = [], []
    for f in range(T):
        near = truth[f] + rng.normal(0, 1, (3, 13)) * jitter
        off = truth[f].copy()
        off[[3, 7]] += np.deg2rad(35)
        poses = np.vstack([near, off[None]])
        ll = np.array([-10.0, -10.0, -10.0, -11.0])
        frames.append(f)
        nodes.append(Nodes(poses, np.repeat(roots[f][None], 4, axis=0), ll, np.zeros(4, dtype=bool)))
    return frames, nodes


def test_with_the_measured_errors_the_trellis_follows_the_images_not_the_smoothest_path():
    frames, nodes = _track(np.random.default_rng(5))
    motion = load_motion_model().at_fps(FPS)
    measured = best_path(frames, nodes, motion, TemporalConfig())
    one_value = best_path(frames, nodes, motion, TemporalConfig(hypothesis_angle_std_by_dof_deg=None))
    # one error for every angle (10 degrees) charges the arms' twist jitter as motion: the smooth wrong path wins
    assert np.mean(one_value.path == 3) > 0.9
    # the errors measured per component let the better-scored hypotheses through
    assert np.mean(measured.path == 3) < 0.1
    assert measured.node.sum() > one_value.node.sum() + 0.9 * T


def test_per_component_errors_widen_each_group_by_twice_their_variance():
    motion = load_motion_model().at_fps(FPS)
    std = (10, 1, 2, 20, 21, 22, 23, 30, 31, 32, 33, 4, 5)
    config = TemporalConfig(hypothesis_angle_std_by_dof_deg=std, hypothesis_root_std_m=0.05)
    v = hypothesis_angle_variances(config)
    r = np.deg2rad(np.asarray(std, dtype=float)) ** 2
    np.testing.assert_allclose(v["torso"], r[:3])
    np.testing.assert_allclose(v["head"], r[11:])
    np.testing.assert_allclose(v["arm"], 0.5 * (r[3:7] + r[7:11]))
    m = between_hypotheses(motion, 1, config)
    for g in ("torso", "head", "arm"):
        np.testing.assert_allclose(m.groups[g].cov - motion.groups[g].cov, 2 * np.diag(v[g]), atol=1e-15)
    np.testing.assert_allclose(m.groups["root"].cov - motion.groups["root"].cov, 2 * 0.05**2 * np.eye(3), atol=1e-15)
    scalar = hypothesis_angle_variances(
        TemporalConfig(hypothesis_angle_std_deg=7.0, hypothesis_angle_std_by_dof_deg=None)
    )
    np.testing.assert_allclose(scalar["arm"], np.full(4, np.deg2rad(7.0) ** 2))


@pytest.mark.parametrize("bad", [(1.0,) * 12, (1.0,) * 12 + (-1.0,), (1.0,) * 12 + (float("nan"),)])
def test_bad_per_component_errors_are_refused(bad):
    with pytest.raises(ValueError, match="hypothesis_angle_std_by_dof_deg must be "):
        TemporalConfig(hypothesis_angle_std_by_dof_deg=bad)
