"""The shared frame loop: the same frames as pre-processing chunk by chunk, with their ground truth."""

import numpy as np
import pytest

from services.io.sequence import open_sequence
from services.pipeline.frames import preprocessed_frames, sequence_backgrounds, sequence_frames
from services.preprocess import PreprocessConfig, chunk_bounds, preprocess_chunk
from tests.services.preprocess.scenes import Walker, make_scene

CONFIG = PreprocessConfig(chunk_frames=3, warmup_frames=1)


@pytest.fixture(scope="module")
def scene():
    return make_scene([Walker((-0.6, -0.4, 1.2), (0.2, 0.3, 1.2), (40, 60, 170))], 7, seed=3)


def _same(a, b):
    assert a.index == b.index and len(a.people) == len(b.people)
    for p, q in zip(a.people, b.people, strict=True):
        np.testing.assert_array_equal(p.position, q.position)
    for v, w in zip(a.views, b.views, strict=True):
        assert v.bbox == w.bbox
        np.testing.assert_array_equal(v.mask, w.mask)
        np.testing.assert_array_equal(v.edges, w.edges)


def test_the_frames_are_those_of_preprocess_chunk_on_the_job_chunks(scene):
    idx = list(range(scene.n_frames))
    expected = []
    for chunk in chunk_bounds(idx, CONFIG):
        expected += preprocess_chunk(scene.read_frame, scene.rig, chunk, idx, CONFIG, scene.backgrounds)
    done = []
    truth = {i: {0: scene.joints[i][0]} for i in idx}
    got = list(
        preprocessed_frames(
            scene.read_frame,
            scene.rig,
            idx,
            CONFIG,
            backgrounds=scene.backgrounds,
            truth=truth.__getitem__,
            progress=done.append,
        )
    )
    assert [f.index for f in got] == idx and sum(done) == len(idx)
    for f, e in zip(got, expected, strict=True):
        _same(f.preprocess, e)
        assert f.truth is truth[f.index]


def test_kept_frames_are_unchanged_and_chunks_without_them_are_skipped(scene):
    idx = list(range(scene.n_frames))
    whole = {f.index: f.preprocess for f in preprocessed_frames(scene.read_frame, scene.rig, idx, CONFIG)}
    done = []
    got = list(preprocessed_frames(scene.read_frame, scene.rig, idx, CONFIG, keep={1, 6}, progress=done.append))
    assert [f.index for f in got] == [1, 6] and all(f.truth is None for f in got)
    for f in got:
        _same(f.preprocess, whole[f.index])
    # frames 3..5 form a chunk without a kept frame: it is not pre-processed (counted at once)
    assert done == [1, 1, 1, 3, 1]


def test_a_sequence_walks_its_first_frames_with_groundtruth_json(scene, tmp_path):
    path = scene.write(tmp_path / "seq")
    with open_sequence(path) as seq:
        assert sequence_backgrounds(seq) is not None
        frames = list(sequence_frames(seq, CONFIG, seq.indices[:4], keep=[0, 3]))
        assert [f.index for f in frames] == [0, 3]
        for f in frames:
            np.testing.assert_allclose(f.truth[0], scene.joints[f.index][0], atol=1e-6)
            expected = preprocess_chunk(
                seq.read_frame, seq.rig, [f.index // 3 * 3], seq.indices, CONFIG, sequence_backgrounds(seq)
            )
            if f.index == 0:
                _same(f.preprocess, expected[0])
