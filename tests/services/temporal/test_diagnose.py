"""The exact best trajectory and its terms, against the trellis's own List Viterbi and brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from services.io.motion_model import load_motion_model
from services.temporal.config import TemporalConfig
from services.temporal.diagnose import best_path, path_terms
from services.temporal.list_viterbi import best_paths
from services.temporal.trellis import Nodes, extend


def _nodes(rng, m, base):
    poses = base + rng.normal(0, 0.15, (m, 13))
    roots = np.array([0.0, 0.0, 1.3]) + rng.normal(0, 0.05, (m, 3))
    return Nodes(poses, roots, rng.normal(-10, 1.0, m), np.zeros(m, dtype=bool))


@pytest.fixture(scope="module")
def trellis():
    rng = np.random.default_rng(3)
    frames = [0, 1, 2, 4, 5]  # a gap of one frame
    base = np.zeros(13)
    nodes = [_nodes(rng, m, base + 0.02 * f) for f, m in zip(frames, (4, 3, 5, 2, 4), strict=True)]
    return frames, nodes, load_motion_model().at_fps(20.0), TemporalConfig(n_best=1, window=10)


def test_the_best_path_is_the_list_viterbis_best_trajectory_and_scores_as_it_does(trellis):
    frames, nodes, motion, config = trellis
    window = None
    for f, n in zip(frames, nodes, strict=True):
        window = extend(window, 0, f, n, motion, config)
    paths, scores, lv_frames = best_paths(window.viterbi, 1)
    got = best_path(frames, nodes, motion, config)
    assert list(lv_frames) == frames
    assert list(got.path) == list(paths[0])
    assert got.score == pytest.approx(float(scores[0]), rel=1e-12, abs=1e-9)


def test_the_best_path_beats_every_other_and_respects_the_allowed_nodes(trellis):
    frames, nodes, motion, config = trellis
    every = [
        path_terms(frames, nodes, p, motion, config).score for p in itertools.product(*(range(len(n)) for n in nodes))
    ]
    assert best_path(frames, nodes, motion, config).score == pytest.approx(max(every))
    allowed = [np.arange(len(n)) == len(n) - 1 for n in nodes]  # only each frame's last node
    only = best_path(frames, nodes, motion, config, allowed)
    assert list(only.path) == [len(n) - 1 for n in nodes]
    assert only.score <= max(every)
    assert only.node.sum() == pytest.approx(sum(float(n.log_likelihood[-1]) for n in nodes))


def test_bad_input_is_refused_with_a_message(trellis):
    frames, nodes, motion, config = trellis
    with pytest.raises(ValueError, match="one Nodes per frame"):
        best_path(frames[:-1], nodes, motion, config)
    with pytest.raises(ValueError, match="increase"):
        best_path(frames[::-1], nodes, motion, config)
    with pytest.raises(ValueError, match="valid node index"):
        path_terms(frames, nodes, [0, 0, 0, 9, 0], motion, config)
