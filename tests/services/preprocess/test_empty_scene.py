"""The empty scene estimated from the sequence itself (model scenes of scenes.py, no background/ frames)."""

from dataclasses import replace

import numpy as np
import pytest

from services.preprocess import PreprocessConfig, Preprocessor, chunk_bounds, pipeline, preprocess_chunk
from services.preprocess.background import to_processing
from services.preprocess.empty_scene import (
    changed_fraction,
    estimate_empty_scene,
    masked_median,
    sample_positions,
)
from tests.services.preprocess.scenes import Walker, make_scene

RED = (40, 60, 170)
CONFIG = PreprocessConfig(chunk_frames=10, warmup_frames=2)
FRAMES = 50


def _run(scene, config=CONFIG, backgrounds=None):
    idx = list(range(scene.n_frames))
    out = []
    for chunk in chunk_bounds(idx, config):
        out += preprocess_chunk(scene.read_frame, scene.rig, chunk, idx, config, backgrounds)
    return out


def _found(scene, results):
    """Per frame: a detection within 15 cm of the true torso; and the other detections (false ones)."""
    found, false = [], 0
    for r in results:
        d = [np.linalg.norm(p.position - scene.roots[r.index][0]) for p in r.people]
        hit = bool(d) and min(d) < 0.15
        found.append(hit)
        false += len(d) - hit
    return np.array(found), false


def test_masked_median_is_numpy_median_of_the_valid_samples(rng):
    stack = rng.integers(0, 256, size=(7, 5, 6, 3), dtype=np.uint8)
    valid = rng.random((7, 5, 6)) < 0.6
    valid[:, 0, 0] = False
    valid[:, 0, 1] = [True, True, False, False, False, False, False]  # an even count: the mean of two, rounded
    med, count = masked_median(stack, valid)
    np.testing.assert_array_equal(count, valid.sum(axis=0))
    for i in range(5):
        for j in range(6):
            if count[i, j]:
                ref = np.round(np.median(stack[valid[:, i, j], i, j].astype(float), axis=0))
                np.testing.assert_array_equal(med[i, j], ref, err_msg=str((i, j)))
    assert (med[0, 0] == 0).all()
    everything, n = masked_median(stack, np.ones((7, 5, 6), bool))
    np.testing.assert_array_equal(everything, np.median(stack, axis=0).round().astype(np.uint8))
    assert (n == 7).all()
    with pytest.raises(ValueError, match=r"valid must be \(7, 5, 6\)"):
        masked_median(stack, valid[:, :4])
    with pytest.raises(ValueError, match=r"stack must be a \(K, h, w, 3\) uint8 array"):
        masked_median(stack.astype(np.int16), valid)


def test_sample_positions_spread_over_the_whole_sequence():
    pos = sample_positions(200, 15)
    assert len(pos) == 15 and pos[0] == 0 and pos[-1] == 199
    assert max(np.diff(pos)) - min(np.diff(pos)) <= 1
    assert sample_positions(5, 15) == [0, 1, 2, 3, 4]
    assert sample_positions(0, 15) == [] and sample_positions(5, 0) == []
    with pytest.raises(ValueError, match="n >= 0 and k >= 0"):
        sample_positions(-1, 3)


def test_changed_fraction_is_the_median_over_the_cameras_of_the_changed_pixels():
    a = [np.full((4, 5, 3), 100, np.uint8) for _ in range(3)]
    b = [x.copy() for x in a]
    b[0][0, :] = 200  # 5 of 20 pixels
    b[1][:2, :] = 130  # 10 of 20
    b[2][:, :] = 110  # a change below the level
    masks = [np.ones((4, 5), bool)] * 3
    assert changed_fraction(a, b, masks, 20.0) == pytest.approx(0.25)
    assert changed_fraction(a, b, [masks[0], None, np.zeros((4, 5), bool)], 20.0) == pytest.approx(0.25)
    assert changed_fraction(a, b, [None, None, None], 20.0) == 1.0


@pytest.fixture(scope="module")
def leaving():
    # stands still (moving arms and body) for 60 % of the sequence, then walks away
    return make_scene([Walker((0.6, -0.4, 1.2), (-0.6, 0.5, 1.2), RED, wait=(0.6, 0.0))], FRAMES, seed=5)


@pytest.fixture(scope="module")
def arriving():
    # walks in, then stands still for 60 % of the sequence
    return make_scene([Walker((0.6, -0.4, 1.2), (-0.6, 0.5, 1.2), RED, wait=(0.0, 0.6))], FRAMES, seed=6)


@pytest.mark.parametrize("name", ["leaving", "arriving"])
def test_a_person_standing_still_for_most_of_the_sequence_is_found_without_background_frames(name, request):
    scene = request.getfixturevalue(name)
    found, false = _found(scene, _run(scene))
    assert found.mean() >= 0.98 and false == 0, (found.mean(), false)


def test_the_estimate_is_the_empty_scene_where_the_person_stood(leaving):
    # the plain median (seed_passes = 0) has them standing there: missed while they stand
    seeds = pipeline.empty_scene(
        leaving.read_frame, leaving.rig, pipeline.lookup_for(leaving.rig, CONFIG), range(FRAMES), CONFIG
    )
    plain = pipeline.empty_scene(
        leaving.read_frame,
        leaving.rig,
        pipeline.lookup_for(leaving.rig, CONFIG),
        range(FRAMES),
        replace(CONFIG, seed_passes=0),
    )
    for cam in leaving.rig.cameras:
        shape = seeds[cam.name][0].shape[:2]
        empty = to_processing(leaving.backgrounds[cam.name][0], shape).astype(float)
        stood = to_processing(leaving.masks[cam.name][0].astype(np.uint8), shape)[..., 0] > 0
        error = np.abs(seeds[cam.name][0].astype(float) - empty).max(axis=2)[stood]
        before = np.abs(plain[cam.name][0].astype(float) - empty).max(axis=2)[stood]
        assert np.median(error) < 10 and np.median(before) > 40, (cam.name, np.median(error), np.median(before))


def test_every_chunk_gets_the_same_estimate_on_one_worker_or_many(leaving):
    idx = list(range(FRAMES))
    lookup = pipeline.lookup_for(leaving.rig, CONFIG)
    pipeline._ESTIMATES.clear()
    first = pipeline.empty_scene(leaving.read_frame, leaving.rig, lookup, idx, CONFIG)
    pipeline._ESTIMATES.clear()
    again = pipeline.empty_scene(leaving.read_frame, leaving.rig, lookup, idx, CONFIG)
    for cam in leaving.rig.names:
        np.testing.assert_array_equal(first[cam][0], again[cam][0])
    # a fresh worker that runs only the fourth chunk, one that runs all of them frame by frame
    pipeline._ESTIMATES.clear()
    alone = preprocess_chunk(leaving.read_frame, leaving.rig, idx[30:40], idx, CONFIG)
    pipeline._ESTIMATES.clear()
    seq = Preprocessor(leaving.read_frame, leaving.rig, idx, CONFIG)
    sequential = [seq.process(i) for i in idx[:40]]
    for a, b in zip(alone, sequential[30:40], strict=True):
        assert a.index == b.index and len(a.people) == len(b.people) == 1
        np.testing.assert_array_equal(a.people[0].position, b.people[0].position)
        for cam in leaving.rig.names:
            np.testing.assert_array_equal(a.foreground[cam], b.foreground[cam])


def test_a_person_who_never_moves_from_their_place_is_missed_as_documented():
    scene = make_scene([Walker((0.2, 0.1, 1.2), (0.2, 0.1, 1.2), RED)], 20, seed=7)
    found, _ = _found(scene, _run(scene))
    assert not found.any()
    # with empty-scene frames they are found
    with_frames, false = _found(scene, _run(scene, backgrounds=scene.backgrounds))
    assert with_frames.all() and false == 0


def test_cameras_with_their_own_background_frames_keep_them(leaving):
    lookup = pipeline.lookup_for(leaving.rig, CONFIG)
    own = {"cam1": leaving.backgrounds["cam1"]}
    seeds = pipeline.empty_scene(leaving.read_frame, leaving.rig, lookup, range(FRAMES), CONFIG, own)
    assert len(seeds["cam1"]) == len(leaving.backgrounds["cam1"])
    np.testing.assert_array_equal(seeds["cam1"][0], to_processing(leaving.backgrounds["cam1"][0], lookup.shapes[1]))
    assert len(seeds["cam0"]) == len(seeds["cam2"]) == 1
    everyone = {c: leaving.backgrounds[c] for c in leaving.rig.names}
    frames_only = pipeline.empty_scene(leaving.read_frame, leaving.rig, lookup, range(FRAMES), CONFIG, everyone)
    assert all(len(frames_only[c]) == len(leaving.backgrounds[c]) for c in leaving.rig.names)


def test_inputs_are_checked(leaving):
    lookup = pipeline.lookup_for(leaving.rig, CONFIG)
    h, w = lookup.shapes[0]
    good = [np.zeros((3, *s, 3), np.uint8) for s in lookup.shapes]
    with pytest.raises(ValueError, match="one stack per camera"):
        estimate_empty_scene(good[:2], lookup, CONFIG)
    with pytest.raises(ValueError, match=rf"samples of camera 0 must be \(K, {h}, {w}, 3\) uint8"):
        estimate_empty_scene([np.zeros((3, h, w + 1, 3), np.uint8), *good[1:]], lookup, CONFIG)
    with pytest.raises(ValueError, match="the same number"):
        estimate_empty_scene([good[0][:2], *good[1:]], lookup, CONFIG)
