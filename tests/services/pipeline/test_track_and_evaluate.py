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
