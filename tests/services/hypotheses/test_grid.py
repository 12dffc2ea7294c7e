import itertools

import numpy as np
import pytest

from services.body.model import DEFAULT_LIMITS, N_DOF, anatomically_plausible, self_collisions
from services.hypotheses.grid import COLLISION_GROUPS, PoseGrid, angle_states, body_configurations


def test_angle_states_counts_explicit_values_and_headings():
    assert np.allclose(np.rad2deg(angle_states(15, 0, DEFAULT_LIMITS)), np.arange(15) * 24.0)
    assert np.allclose(np.rad2deg(angle_states(6, 6, DEFAULT_LIMITS)), [0, 30, 60, 90, 120, 150])
    assert np.allclose(angle_states(1, 1, DEFAULT_LIMITS), [0.0])
    assert np.allclose(np.rad2deg(angle_states((10.0, 60.0), 3, DEFAULT_LIMITS)), [10.0, 60.0])


@pytest.mark.parametrize(
    ("spec", "index", "message"),
    [
        (0, 3, "positive count"),
        ((10.0,), 0, "torso_phi states must be a count"),
        ((200.0,), 3, "within the joint limits"),
        ((10.0, 10.0), 3, "distinct"),
    ],
)
def test_angle_states_reject_bad_specs(spec, index, message):
    with pytest.raises(ValueError, match=message):
        angle_states(spec, index, DEFAULT_LIMITS)


def test_collision_groups_partition_every_checked_pair():
    pairs = sorted(p for group in COLLISION_GROUPS.values() for p in group)
    from services.body.model import COLLISION_PAIRS

    assert pairs == sorted(COLLISION_PAIRS)
    assert set(COLLISION_GROUPS) <= {"L", "R", "H", "HL", "HR", "LR"}


def _brute_force(states):
    """Every combination of the 12 body angles, filtered with the body model's own functions."""
    idx = np.array(list(itertools.product(*[range(len(s)) for s in states[1:]])), dtype=np.int64)
    P = np.zeros((len(idx), N_DOF))
    for j in range(1, N_DOF):
        P[:, j] = states[j][idx[:, j - 1]]
    ok = anatomically_plausible(P) & ~self_collisions(P)
    return {tuple(r) for r in idx[ok]}


def test_factorised_enumeration_equals_brute_force_with_self_collisions():
    # arms crossing in front, hands near the head and a turned head: every collision group occurs
    specs = [
        1,
        1,
        2,
        (-40.0, 20.0, 120.0),
        (0.0, 80.0),
        (-60.0, 60.0),
        (60.0, 150.0),
        (-40.0, 20.0, 120.0),
        (0.0, 80.0),
        (-60.0, 60.0),
        (60.0, 150.0),
        (-70.0, 70.0),
        1,
    ]
    states = [angle_states(s, i, DEFAULT_LIMITS) for i, s in enumerate(specs)]
    cfg = body_configurations(states)
    got = {tuple(int(v) for v in r) for r in cfg.states}
    expected = _brute_force(states)
    assert len(got) == cfg.n_configs == len(cfg.states)
    assert got == expected
    assert cfg.counts["grid_without_phi"] == 2 * (3 * 2 * 2 * 2) ** 2 * 2
    assert cfg.n_configs < cfg.counts["plausible_without_phi"] < cfg.counts["grid_without_phi"]
    counted = body_configurations(states, materialise=False)
    assert counted.states is None and counted.n_configs == cfg.n_configs


def test_pose_grid_ids_poses_and_heading_shifts():
    specs = [6, 1, 1, (10.0, 90.0), 1, 1, (15.0,), (10.0, 90.0), 1, 1, (15.0,), 1, 1]
    states = [angle_states(s, i, DEFAULT_LIMITS) for i, s in enumerate(specs)]
    grid = PoseGrid(tuple(states), body_configurations(states).states)
    ids = np.arange(grid.n_poses)
    P = grid.poses(ids)
    assert grid.n_poses == 6 * grid.n_configs and P.shape == (grid.n_poses, N_DOF)
    assert np.allclose(P[:, 0], (ids // grid.n_configs) * np.pi / 3)
    shifted = grid.shifted(ids, 2)
    Q = grid.poses(shifted)
    assert np.allclose(Q[:, 1:], P[:, 1:])
    assert np.allclose(np.mod(Q[:, 0] - P[:, 0], 2 * np.pi), 2 * np.pi / 3)
    assert np.array_equal(grid.shifted(shifted, -2), ids)
    with pytest.raises(ValueError, match="pose ids must lie"):
        grid.poses(np.array([grid.n_poses]))
