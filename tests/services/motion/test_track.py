import json
from pathlib import Path

import numpy as np
import pytest

from services.body.model import wrap_angle
from services.motion.procedural import procedural_motion
from services.motion.track import BodyMotion, concatenate, resample
from services.scene.synth import SPLIT_FILE, clip_kind, read_split


def test_resample_keeps_the_duration_and_unit_vectors():
    m = procedural_motion(3.0, fps=30.0, seed=1)
    r = resample(m, 20.0)
    assert r.n_frames == 60 and r.fps == 20.0
    np.testing.assert_allclose(np.linalg.norm(r.legs, axis=-1), 1.0)
    np.testing.assert_allclose(
        r.pelvis_rot @ np.transpose(r.pelvis_rot, (0, 2, 1)), np.tile(np.eye(3), (60, 1, 1)), atol=1e-9
    )
    np.testing.assert_allclose(r.angles[0], m.angles[0])


def test_concatenate_joins_without_jumps():
    a = procedural_motion(3.0, seed=1, actions=("walk",))
    b = procedural_motion(3.0, seed=2, actions=("wave",))
    j = concatenate(a, b, blend=0.5)
    assert j.n_frames == a.n_frames + b.n_frames - 10
    step = np.linalg.norm(np.diff(j.pelvis[:, :2], axis=0), axis=1)
    assert step.max() < 0.15
    assert np.abs(np.diff(j.angles[:, 0])).max() < 0.3
    np.testing.assert_array_equal(j.angles[:50], a.angles[:50])


def test_transformed_turns_everything_together():
    m = procedural_motion(2.0, seed=3)
    t = m.transformed(np.pi / 2, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(t.pelvis[:, 0], 1.0 - m.pelvis[:, 1], atol=1e-12)
    np.testing.assert_allclose(t.angles[:, 0], m.angles[:, 0] + np.pi / 2)
    np.testing.assert_allclose(wrap_angle(t.heading - m.heading - np.pi / 2), 0.0, atol=1e-9)


@pytest.fixture
def captured(tmp_path):
    from services.motion.bvh import read_bvh
    from services.motion.retarget import retarget
    from tests.services.motion.samples import LEFT_ARM_UP, REST, frame, simple_bvh

    frames = [REST] * 4 + [LEFT_ARM_UP] * 4 + [frame(Spine=(0.0, 0.0, 30.0))] * 4
    path = tmp_path / "c.bvh"
    path.write_text(simple_bvh(frames, frame_time=0.05))
    return retarget(read_bvh(path), fps=20.0)


def test_the_captured_skeleton_travels_with_the_motion(captured):
    m = captured
    t = m.transformed(np.pi / 2, np.array([1.0, 2.0, 0.0]))
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(t.upper.chest, Rz @ m.upper.chest, atol=1e-12)
    np.testing.assert_allclose(t.upper.arms[:, 1, 2], Rz @ m.upper.arms[:, 1, 2], atol=1e-12)
    np.testing.assert_allclose(t.upper.limbs, m.upper.limbs @ Rz.T, atol=1e-12)
    cut = m.frames(3, 9)
    np.testing.assert_array_equal(cut.upper.head, m.upper.head[3:9])
    held = m.take(np.array([0, 0, 11]))
    np.testing.assert_array_equal(held.upper.limbs, m.upper.limbs[[0, 0, 11]])
    r = resample(m, 30.0)
    assert r.upper.chest.shape == (18, 3, 3)
    np.testing.assert_allclose(
        r.upper.clavicles @ np.swapaxes(r.upper.clavicles, -1, -2), np.broadcast_to(np.eye(3), (18, 2, 3, 3)), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.norm(r.upper.limbs, axis=-1), 1.0)
    joined = concatenate(m, t, blend=0.2)
    assert joined.upper.chest.shape[0] == joined.n_frames
    np.testing.assert_array_equal(joined.upper.chest[:5], m.upper.chest[:5])
    # joined with procedural motion (no captured skeleton) it has none
    assert concatenate(m, procedural_motion(1.0, seed=0), blend=0.2).upper is None


def test_a_motion_checks_its_arrays():
    m = procedural_motion(1.0, seed=0)
    with pytest.raises(ValueError, match="legs must have shape"):
        BodyMotion("x", 20.0, m.angles, m.pelvis, m.pelvis_rot, m.legs[:, :1], m.wrists, 0.9)


def test_split_file_is_disjoint_and_documented():
    doc = json.loads(Path(SPLIT_FILE).read_text())
    assert "benchmark" in doc["about"] and "train" in doc["about"]
    split = read_split()
    assert not {Path(p).stem for p in split["train"]} & {Path(p).stem for p in split["benchmark"]}
    kinds = {clip_kind(Path(p).stem) for p in split["benchmark"]}
    assert {"wave", "turn-left", "turn-right", "point", "walk", "raise"} <= kinds


def test_split_file_covers_every_clip_of_the_data(shared_data):
    root = shared_data / "mocap"
    files = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.suffix.lower() in (".bvh", ".amc")}
    split = read_split()
    listed = split["train"] + split["benchmark"]
    assert sorted(listed) == sorted(files)
