"""The List Viterbi recursion against plain Viterbi, hmmlearn, brute-force enumeration and its numpy reference."""

from __future__ import annotations

import io
import itertools

import numpy as np
import pytest

from services.temporal.list_viterbi import (
    ListViterbi,
    WindowState,
    best_paths,
    best_paths_reference,
    list_viterbi_step,
    list_viterbi_step_reference,
)

NEG = -np.inf


def random_trellis(rng, sizes, p_impossible=0.0, integer=False):
    """Node log-likelihoods and transitions (from the last non-empty frame) for frame sizes ``sizes``."""
    lls, trans = [], []
    last = 0
    for m in sizes:
        ll = rng.integers(-3, 2, m).astype(float) if integer else rng.normal(size=m)
        tr = rng.integers(-3, 2, (last, m)).astype(float) if integer else rng.normal(size=(last, m)) * 2
        ll[rng.random(m) < p_impossible] = NEG
        tr[rng.random(tr.shape) < p_impossible] = NEG
        lls.append(ll)
        trans.append(tr if last else None)
        if m:
            last = m
    return lls, trans


def run(lls, trans, n_best, window, step=list_viterbi_step, frames=None):
    state = None
    states = []
    for t, (ll, tr) in enumerate(zip(lls, trans, strict=True)):
        state = step(state, ll, tr, t if frames is None else frames[t], n_best, window)
        states.append(state)
    return states


def brute_force(lls, trans):
    """Every trajectory with a finite score, as (score, node per frame with -1 for empty frames), best first.

    Scores are summed in the recursion's order, so they are bitwise equal; ties are ordered by the
    node sequence read backwards, as the module documents.
    """
    nonempty = [t for t, ll in enumerate(lls) if len(ll)]
    out = []
    for combo in itertools.product(*(range(len(lls[t])) for t in nonempty)):
        s = lls[nonempty[0]][combo[0]]
        for a in range(1, len(combo)):
            s = (s + trans[nonempty[a]][combo[a - 1], combo[a]]) + lls[nonempty[a]][combo[a]]
        if s > NEG:
            path = [-1] * len(lls)
            for t, j in zip(nonempty, combo, strict=True):
                path[t] = j
            out.append((s, path))
    out.sort(key=lambda sp: (-sp[0], tuple(reversed(sp[1]))))
    return out


def plain_viterbi(lls, trans):
    """The single best path by the textbook recursion (argmax and back pointers)."""
    score = lls[0].copy()
    back = []
    for ll, tr in zip(lls[1:], trans[1:], strict=True):
        cand = score[:, None] + tr
        back.append(np.argmax(cand, axis=0))
        score = cand.max(axis=0) + ll
    path = [int(np.argmax(score))]
    for b in reversed(back):
        path.append(int(b[path[-1]]))
    return path[::-1], float(score.max())


def assert_states_equal(a: WindowState, b: WindowState):
    assert (a.n_best, a.window, a.scores_frame) == (b.n_best, b.window, b.scores_frame)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.scores, b.scores)
    assert len(a.prev_node) == len(b.prev_node)
    for x, y in zip(a.prev_node + a.prev_rank, b.prev_node + b.prev_rank, strict=True):
        np.testing.assert_array_equal(x, y)


def assert_best_equal(a, b):
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_the_best_path_is_plain_viterbis_with_varying_frame_sizes():
    rng = np.random.default_rng(0)
    for _ in range(5):
        sizes = rng.integers(1, 12, 15)
        lls, trans = random_trellis(rng, sizes)
        state = run(lls, trans, n_best=4, window=50)[-1]
        paths, scores, frames = best_paths(state)
        path, score = plain_viterbi(lls, trans)
        assert paths[0].tolist() == path
        assert scores[0] == pytest.approx(score, abs=1e-9)
        np.testing.assert_array_equal(frames, np.arange(15))
        assert np.all(np.diff(scores) <= 0)


def test_the_best_path_is_hmmlearns_viterbi_decoding():
    from hmmlearn.base import BaseHMM

    class FrameHMM(BaseHMM):
        """An HMM whose emission log-likelihoods are given per frame (X holds frame numbers)."""

        def _compute_log_likelihood(self, X):
            return self.frame_log_lik[np.asarray(X)[:, 0]]

        def _check(self):
            pass

    rng = np.random.default_rng(1)
    m, n_frames = 9, 40
    for _ in range(3):
        transmat = rng.random((m, m)) ** 3
        transmat /= transmat.sum(axis=1, keepdims=True)
        frame_ll = rng.normal(size=(n_frames, m)) * 2
        hmm = FrameHMM(n_components=m)
        hmm.startprob_ = np.full(m, 1.0 / m)
        hmm.transmat_ = transmat
        hmm.frame_log_lik = frame_ll
        log_prob, states = hmm.decode(np.arange(n_frames)[:, None], algorithm="viterbi")
        lv = ListViterbi(n_best=3, window=n_frames)
        for t in range(n_frames):
            lv.push(frame_ll[t], None if t == 0 else np.log(transmat), t)
        paths, scores, _ = lv.best()
        np.testing.assert_array_equal(paths[0], states)
        # hmmlearn adds the uniform start's log(1/m)
        assert scores[0] + np.log(1.0 / m) == pytest.approx(log_prob, abs=1e-9)


@pytest.mark.parametrize("n_best", [1, 5, 40, 500])
def test_the_n_best_are_the_brute_force_enumerations(n_best):
    rng = np.random.default_rng(3)
    sizes = [3, 4, 2, 5, 3, 4]  # 1440 trajectories, of them 324 possible
    lls, trans = random_trellis(rng, sizes, p_impossible=0.15)
    expect = brute_force(lls, trans)[:n_best]
    paths, scores, _ = best_paths(run(lls, trans, n_best, window=10)[-1])
    assert len(expect) == min(n_best, 324)
    assert paths.shape == (len(expect), len(sizes))
    np.testing.assert_array_equal(scores, [s for s, _ in expect])
    np.testing.assert_array_equal(paths, [p for _, p in expect])


def test_a_short_window_returns_the_windows_part_of_the_n_best_whole_trajectories():
    rng = np.random.default_rng(3)
    sizes = [3, 2, 4, 3, 2, 3, 4, 2]
    lls, trans = random_trellis(rng, sizes, p_impossible=0.1)
    n_best, window = 30, 3
    expect = brute_force(lls, trans)[:n_best]
    states = run(lls, trans, n_best, window)
    state = states[-1]
    assert [len(s.frames) for s in states] == [1, 2, 3, 3, 3, 3, 3, 3]
    paths, scores, frames = best_paths(state)
    np.testing.assert_array_equal(frames, [5, 6, 7])
    np.testing.assert_array_equal(scores, [s for s, _ in expect])
    np.testing.assert_array_equal(paths, [p[-window:] for _, p in expect])
    # whole trajectories that differ only before the window have the same window part
    assert len({tuple(p) for p in paths.tolist()}) < len(paths)


def test_ties_go_by_the_node_sequence_read_backwards():
    rng = np.random.default_rng(4)
    sizes = [3, 3, 2, 4, 3]
    lls, trans = random_trellis(rng, sizes, integer=True)
    expect = brute_force(lls, trans)
    scores_all = [s for s, _ in expect]
    assert len(set(scores_all)) < len(scores_all) / 4  # many ties
    for n_best in (7, 50, 216):
        paths, scores, _ = best_paths(run(lls, trans, n_best, window=5)[-1])
        np.testing.assert_array_equal(scores, scores_all[:n_best])
        np.testing.assert_array_equal(paths, [p for _, p in expect[:n_best]])


def test_all_equal_scores_give_reversed_lexicographic_order():
    sizes = [2, 3, 2]
    lls = [np.zeros(m) for m in sizes]
    trans = [None, np.zeros((2, 3)), np.zeros((3, 2))]
    paths, scores, _ = best_paths(run(lls, trans, n_best=5, window=3)[-1])
    np.testing.assert_array_equal(paths, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0]])
    np.testing.assert_array_equal(scores, np.zeros(5))


def test_compiled_and_reference_steps_agree_exactly():
    rng = np.random.default_rng(5)
    sizes = [int(x) for x in rng.integers(0, 40, 25)]
    sizes[0] = 0
    sizes[3:5] = [0, 0]
    for integer, p_imp in ((False, 0.1), (True, 0.3)):
        lls, trans = random_trellis(rng, sizes, p_impossible=p_imp, integer=integer)
        fast = run(lls, trans, n_best=30, window=8)
        slow = run(lls, trans, n_best=30, window=8, step=list_viterbi_step_reference)
        for a, b in zip(fast, slow, strict=True):
            assert_states_equal(a, b)
            for k in (None, 1, 13):
                assert_best_equal(best_paths(a, k), best_paths_reference(b, k))
                assert_best_equal(best_paths(a, k), best_paths_reference(a, k))


def test_rows_are_sorted_and_padded_with_impossible_entries():
    rng = np.random.default_rng(6)
    lls, trans = random_trellis(rng, [4, 5, 3], p_impossible=0.2)
    state = run(lls, trans, n_best=50, window=3)[-1]
    s = state.scores
    finite = s > NEG
    assert np.all(np.diff(np.where(finite, s, -1e300), axis=1) <= 0)
    # finite entries first, then -inf with back pointers -1
    assert np.all(finite[:, :-1] | ~finite[:, 1:])
    assert np.all((state.prev_node[-1] == -1) == ~finite)
    assert state.n_paths == int(finite.sum()) < 50
    assert best_paths(state)[0].shape[0] == state.n_paths


def test_empty_frames_are_recorded_and_bridged():
    rng = np.random.default_rng(7)
    sizes = [0, 3, 0, 0, 4, 2, 0, 3, 0]
    lls, trans = random_trellis(rng, sizes, p_impossible=0.1)
    # the transition after the empty frames 2 and 3 comes from frame 1's three nodes
    assert trans[4].shape == (3, 4) and trans[7].shape == (2, 3)
    expect = brute_force(lls, trans)[:20]
    states = run(lls, trans, n_best=20, window=9)
    paths, scores, frames = best_paths(states[-1])
    np.testing.assert_array_equal(paths, [p for _, p in expect])
    np.testing.assert_array_equal(scores, [s for s, _ in expect])
    np.testing.assert_array_equal(frames, np.arange(9))
    assert np.all(paths[:, [0, 2, 3, 6, 8]] == -1)
    assert states[-1].scores_frame == 7 and states[-1].scores.shape == (3, 20)
    assert states[0].scores_frame == -1 and best_paths(states[0])[0].shape == (0, 1)
    # an empty frame accepts None or an (M_last, 0) transition
    s = list_viterbi_step(states[-1], np.zeros(0), np.zeros((3, 0)), 9, 20, 9)
    assert s.scores is states[-1].scores and s.sizes.tolist() == [3, 0, 0, 4, 2, 0, 3, 0, 0]


def test_a_window_of_empty_frames_returns_minus_one_everywhere():
    lv = ListViterbi(n_best=4, window=2)
    lv.push([0.0, -1.0], None, 0)
    lv.push([], None, 1)
    lv.push([], None, 2)
    paths, scores, frames = lv.best()
    np.testing.assert_array_equal(paths, [[-1, -1], [-1, -1]])
    np.testing.assert_array_equal(scores, [0.0, -1.0])
    np.testing.assert_array_equal(frames, [1, 2])
    lv.push([5.0], [[0.0], [0.0]], 3)
    np.testing.assert_array_equal(lv.best()[0], [[-1, 0], [-1, 0]])


def test_when_every_trajectory_becomes_impossible_none_is_returned():
    lv = ListViterbi(n_best=3, window=4)
    lv.push([0.0, 1.0], None, 0)
    lv.push([0.0], [[NEG], [NEG]], 1)
    lv.push([0.0, 0.0], [[0.0, 0.0]], 2)
    paths, scores, frames = lv.best()
    assert paths.shape == (0, 3) and scores.shape == (0,) and lv.state.n_paths == 0
    np.testing.assert_array_equal(frames, [0, 1, 2])


def test_a_checkpoint_resumes_identically(tmp_path):
    rng = np.random.default_rng(8)
    sizes = [5, 0, 6, 4, 7, 0, 5, 6, 3, 4]
    lls, trans = random_trellis(rng, sizes, p_impossible=0.1)
    frames = [10, 11, 13, 14, 15, 20, 21, 22, 23, 24]
    states = run(lls, trans, n_best=12, window=4, frames=frames)
    for cut in (0, 1, 5):
        buf = io.BytesIO()
        np.savez(buf, **states[cut].to_arrays())
        buf.seek(0)
        with np.load(buf) as npz:
            back = WindowState.from_arrays(npz)
        assert_states_equal(back, states[cut])
        assert_best_equal(best_paths(back), best_paths(states[cut]))
        s = back
        for t in range(cut + 1, len(sizes)):
            s = list_viterbi_step(s, lls[t], trans[t], frames[t], 12, 4)
        assert_states_equal(s, states[-1])
        assert_best_equal(best_paths(s), best_paths(states[-1]))
    empty = WindowState.from_arrays(WindowState.empty(7, 3).to_arrays())
    assert empty.n_best == 7 and empty.window == 3 and empty.last_frame is None


def test_the_class_agrees_with_the_pure_function_and_old_states_stay_unchanged():
    rng = np.random.default_rng(9)
    sizes = [4, 6, 0, 5, 3, 6, 2]
    lls, trans = random_trellis(rng, sizes, p_impossible=0.1)
    states = run(lls, trans, n_best=10, window=3)
    before = [best_paths(s) for s in states]
    lv = ListViterbi(n_best=10, window=3)
    for t, (ll, tr) in enumerate(zip(lls, trans, strict=True)):
        lv.push(ll, tr, t)
        assert_states_equal(lv.state, states[t])
        assert_best_equal(lv.best(), best_paths(states[t]))
        assert_best_equal(lv.best(4), best_paths(states[t], 4))
    for s, b in zip(states, before, strict=True):
        assert_best_equal(best_paths(s), b)
    with pytest.raises(ValueError, match="read-only"):
        states[-1].scores[0, 0] = 1.0
    resumed = ListViterbi(n_best=10, window=3, state=states[3])
    for t in range(4, len(sizes)):
        resumed.push(lls[t], trans[t], t)
    assert_states_equal(resumed.state, lv.state)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda s: list_viterbi_step(s, np.zeros((2, 2)), np.zeros((3, 2)), 5, 4, 3), r"node_log_lik must be \(M,\)"),
        (lambda s: list_viterbi_step(s, np.zeros(2), np.zeros((2, 2)), 5, 4, 3), r"trans_log must be \(M_prev, M\)"),
        (lambda s: list_viterbi_step(s, np.zeros(2), None, 5, 4, 3), "trans_log is needed"),
        (lambda s: list_viterbi_step(s, [0.0, np.nan], np.zeros((3, 2)), 5, 4, 3), "NaN or"),
        (lambda s: list_viterbi_step(s, np.zeros(2), np.full((3, 2), np.inf), 5, 4, 3), "NaN or"),
        (lambda s: list_viterbi_step(s, np.zeros(2), np.zeros((3, 2)), 0, 4, 3), "increasing order"),
        (lambda s: list_viterbi_step(s, np.zeros(2), np.zeros((3, 2)), 5, 5, 3), "n_best=4, window=3"),
        (lambda s: list_viterbi_step(None, np.zeros(2), None, 0, 0, 3), "n_best must be"),
        (lambda s: list_viterbi_step(None, np.zeros(2), None, 0, 4, 0), "window must be"),
        (lambda s: list_viterbi_step(None, np.zeros(2), None, 1.5, 4, 3), "frame must be an integer"),
        (lambda s: best_paths(s, 5), "k must be"),
        (lambda s: best_paths(s, 0), "k must be"),
        (lambda s: ListViterbi(n_best=8, window=3, state=s), "the state was made with"),
        (lambda s: WindowState.from_arrays({"n_best": np.array(4)}), "missing window"),
    ],
)
def test_bad_inputs_are_refused(call, message):
    state = list_viterbi_step(None, np.zeros(3), None, 0, 4, 3)
    with pytest.raises(ValueError, match=message):
        call(state)


def test_a_damaged_checkpoint_is_refused():
    arrays = list_viterbi_step(None, np.zeros(3), None, 0, 4, 3).to_arrays()
    with pytest.raises(ValueError, match=r"prev_node must be \(3, 4\)"):
        WindowState.from_arrays({**arrays, "prev_node": np.zeros((2, 4), np.int16)})
    with pytest.raises(ValueError, match=r"scores must be \(M, 4\)"):
        WindowState.from_arrays({**arrays, "scores": np.zeros((3, 5))})
