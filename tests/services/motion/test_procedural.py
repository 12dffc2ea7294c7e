import numpy as np
import pytest

from services.body.model import anatomically_plausible, within_limits, wrap_angle
from services.motion.procedural import ACTIONS, procedural_motion


def _wrapped(m):
    P = m.angles.copy()
    P[:, 0] = wrap_angle(P[:, 0])
    return P


@pytest.mark.parametrize("seed", range(6))
def test_procedural_motion_respects_the_joint_limits(seed):
    m = procedural_motion(20.0, fps=20.0, seed=seed)
    assert m.n_frames == 400
    P = _wrapped(m)
    assert within_limits(P).all()
    assert anatomically_plausible(P).all()
    # smooth: no joint moves faster than 8 rad/s, the pelvis no faster than 3 m/s
    assert np.abs(np.diff(m.angles, axis=0)).max() * m.fps < 8.0
    assert np.linalg.norm(np.diff(m.pelvis, axis=0), axis=1).max() * m.fps < 3.0
    assert np.linalg.norm(m.pelvis[:, :2], axis=1).max() < 2.5


@pytest.mark.parametrize("action", ACTIONS)
def test_each_action_alone_respects_the_limits(action):
    m = procedural_motion(6.0, seed=3, actions=(action,))
    assert within_limits(_wrapped(m)).all()
    assert anatomically_plausible(_wrapped(m)).all()


def test_the_same_seed_gives_the_same_motion_and_another_seed_another():
    a, b, c = procedural_motion(5.0, seed=7), procedural_motion(5.0, seed=7), procedural_motion(5.0, seed=8)
    np.testing.assert_array_equal(a.angles, b.angles)
    np.testing.assert_array_equal(a.legs, b.legs)
    assert not np.allclose(a.angles, c.angles)


def test_turns_go_through_360_degrees_and_waving_raises_an_arm():
    m = procedural_motion(4.0, seed=1, actions=("turn360",))
    turned = np.rad2deg(abs(m.angles[-1, 0] - m.angles[0, 0]))
    assert turned > 300
    w = procedural_motion(3.0, seed=2, actions=("wave",))
    phi = np.rad2deg(np.maximum(w.angles[:, 3], w.angles[:, 7]))
    assert phi[20:40].min() > 80


def test_walking_moves_and_steps():
    m = procedural_motion(4.0, seed=4, actions=("walk",))
    dist = np.linalg.norm(np.diff(m.pelvis[:, :2], axis=0), axis=1).sum()
    assert 2.5 < dist < 6.0
    # the thighs swing in opposite phase
    fwd = np.einsum("fi,fi->f", m.legs[:, 0, 0], m.pelvis_rot[:, :, 0])
    fwd_r = np.einsum("fi,fi->f", m.legs[:, 1, 0], m.pelvis_rot[:, :, 0])
    assert np.corrcoef(fwd[20:], fwd_r[20:])[0, 1] < -0.5


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="unknown actions"):
        procedural_motion(1.0, actions=("dance",))
    with pytest.raises(ValueError, match="positive"):
        procedural_motion(0.0)
