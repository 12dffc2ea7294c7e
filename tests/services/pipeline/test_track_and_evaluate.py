import itertools

import numpy as np
import pytest

from services.pipeline.evaluate import match_people, summarize
from services.pipeline.track import Tracker, associate, track_people


def test_association_keeps_ids_along_smooth_paths_and_starts_new_ones():
    a = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    step = np.array([0.1, 0.0, 0.0])
    frames = [a, a + step, (a + 2 * step)[::-1], np.vstack([a + 3 * step, [[-1.5, 1.5, 1.0]]])]
    ids = track_people(frames, max_step=0.5)
    assert ids == [[0, 1], [0, 1], [1, 0], [0, 1, 2]]


def test_a_jump_larger_than_the_step_starts_a_new_track():
    ids = track_people(
        [np.array([[0.0, 0, 1]]), np.array([[1.0, 0, 1]]), np.zeros((0, 3)), np.array([[1.0, 0, 1]])], 0.5
    )
    assert ids == [[0], [1], [], [2]]


def test_stateful_tracker_agrees_with_the_function(rng):
    frames = [rng.normal(size=(rng.integers(0, 4), 3)) * 0.3 + k * 0.05 for k in range(30)]
    t = Tracker(0.4)
    assert [t.step(f) for f in frames] == track_people(frames, 0.4)
    with pytest.raises(ValueError, match="max_step must be positive"):
        Tracker(0)


def test_greedy_association_prefers_the_closest_pair():
    ids, nxt = associate({0: np.array([0.0, 0, 0]), 1: np.array([0.3, 0, 0])}, np.array([[0.25, 0, 0]]), 2, 1.0)
    assert ids == [1] and nxt == 2


def test_people_are_matched_with_the_hungarian_method():
    est = np.array([[0.0, 0, 1], [1.0, 0, 1], [5.0, 5, 1]])
    tru = np.array([[1.1, 0, 1], [0.1, 0, 1]])
    assert match_people(est, tru) == [(0, 1), (1, 0)]
    # a brute-force check against every assignment
    rng = np.random.default_rng(1)
    for _ in range(20):
        e, t = rng.normal(size=(4, 3)), rng.normal(size=(3, 3))
        pairs = match_people(e, t, max_distance=100)
        cost = sum(np.linalg.norm(e[i] - t[j]) for i, j in pairs)
        import itertools

        best = min(sum(np.linalg.norm(e[p[j]] - t[j]) for j in range(3)) for p in itertools.permutations(range(4), 3))
        assert cost == pytest.approx(best)
    assert match_people(np.zeros((0, 3)), tru) == []
    assert match_people(est, tru, max_distance=0.05) == []


def test_summaries_skip_missing_values():
    assert summarize([1.0, None, 3.0]) == (2.0, 1.0, 2)
    assert summarize([None]) == (None, None, 0)


def _brute_force_matching(e, t, max_distance):
    """Every one-to-one matching of allowed pairs: the most pairs, then the least total distance."""
    d = np.linalg.norm(e[:, None] - t[None], axis=2)
    best_key, best = None, []
    for choice in itertools.product([None, *range(len(t))], repeat=len(e)):
        used = [j for j in choice if j is not None]
        if len(set(used)) < len(used) or any(j is not None and d[i, j] > max_distance for i, j in enumerate(choice)):
            continue
        pairs = [(i, j) for i, j in enumerate(choice) if j is not None]
        key = (-len(pairs), sum(d[i, j] for i, j in pairs))
        if best_key is None or key < best_key:
            best_key, best = key, pairs
    return best


def test_matching_agrees_with_a_brute_force_enumeration_of_gated_assignments():
    rng = np.random.default_rng(7)
    for _ in range(300):
        p, q = rng.integers(0, 5, size=2)
        e, t = rng.uniform(0, 2, size=(p, 3)), rng.uniform(0, 2, size=(q, 3))
        radius = float(rng.uniform(0.3, 1.5))
        assert match_people(e, t, radius) == _brute_force_matching(e, t, radius)


def test_a_far_pair_does_not_displace_two_near_ones():
    est = np.array([[0.1, 0.0, 1.0], [0.9, 0.0, 1.0]])
    tru = np.array([[0.0, 0.0, 1.0], [-0.7, 0.3, 1.0]])
    # least total distance without the gate: (0, 0) and the far (1, 1), 1.63 m apart, which is then dropped
    assert match_people(est, tru, max_distance=1.0) == [(0, 1), (1, 0)]
    assert match_people(est, tru, max_distance=np.inf) == [(0, 0), (1, 1)]


def test_matching_is_deterministic_on_ties_and_checks_its_inputs():
    est = np.array([[0.0, 0, 1], [1.0, 0, 1]])
    tru = np.array([[0.5, 0, 1]])
    assert match_people(est, tru) == match_people(est.copy(), tru.copy()) == [(0, 0)]
    assert match_people(est, tru, max_distance=0.5) == [(0, 0)]  # the gate is inclusive
    with pytest.raises(ValueError, match="max_distance must be a non-negative distance"):
        match_people(est, tru, max_distance=-1.0)
    with pytest.raises(ValueError, match="must be finite"):
        match_people(np.array([[np.nan, 0, 1]]), tru)
