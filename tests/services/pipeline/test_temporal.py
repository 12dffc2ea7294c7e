"""The temporal stage (List Viterbi per person) on synthetic stage-1 records: no rendering needed.

Each frame's detections hold the true pose (with a little noise), the same pose turned by 180 degrees
(the bimodal single-frame answer of the paper's Figure 5) and random poses; the turned pose scores
best in some frames. The single-frame choice then jumps between the two; the List Viterbi keeps to
the true trajectory because the turn would need an impossible change between frames.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.body.model import forward_kinematics
from services.io.temporal import decode_temporal_state, encode_temporal_state
from services.pipeline.config import job_config
from services.pipeline.records import (
    Candidates,
    FrameObservation,
    Hypotheses,
    PersonObservation,
    TemporalState,
    TrajectoryState,
)
from services.pipeline.stages import TrajectoryStage
from services.pipeline.temporal import TemporalStage, stage_two, with_smoothed
from tests.helpers.scenes import small_rig

FPS = 20.0
N_FRAMES = 40


def _truth_motion(n: int, start: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    poses = np.zeros((n, 13))
    t = np.arange(n) / FPS
    poses[:, 0] = 0.4 * t  # a slow turn
    poses[:, 3] = 0.3 + 0.2 * np.sin(2 * t)  # left arm abduction
    poses[:, 7] = 0.3 + 0.2 * np.cos(2 * t)  # right arm abduction
    poses[:, 6] = 0.5
    poses[:, 10] = 0.5
    roots = start + np.outer(t, [0.8, 0.1, 0.0]) + np.array([0.0, 0.0, 1.3])
    return poses, roots


def _person(
    pid: int, pose: np.ndarray, root: np.ndarray, flip_wins: bool, rng: np.random.Generator
) -> PersonObservation:
    true = pose + rng.normal(0, 0.01, 13)
    turned = pose.copy()
    turned[0] = np.angle(np.exp(1j * (pose[0] + np.pi)))
    others = pose + rng.normal(0, 0.6, (6, 13))
    poses = np.vstack([true, turned, others])
    roots = np.repeat(root[None], len(poses), axis=0) + rng.normal(0, 0.01, (len(poses), 3))
    ll = np.concatenate([[-10.0, -10.5 if not flip_wins else -9.5], -14.0 + rng.normal(0, 0.5, 6)])
    order = np.argsort(-ll, kind="stable")
    h = Hypotheses(
        poses=poses[order],
        roots=roots[order],
        log_likelihood=ll[order],
        part_log_likelihood=np.repeat(ll[order, None], 3, axis=1) / 3,
        shape_distance=-ll[order],
        cameras=np.full(len(poses), 3, dtype=np.int64),
        candidate_rank=order.astype(np.int64),
    )
    return PersonObservation(
        id=pid,
        position=root.copy(),
        lower=root - 0.5,
        upper=root + 0.5,
        height_m=1.75,
        n_voxels=1000,
        views=(),
        candidates=Candidates.empty(),
        hypotheses=h,
        evidence=None,
    )


def _rig():
    return replace(small_rig(), fps=FPS)


@pytest.fixture(scope="module")
def sequence():
    rng = np.random.default_rng(7)
    people = [
        _truth_motion(N_FRAMES, np.array([0.0, -1.0, 0.0]), rng),
        _truth_motion(N_FRAMES, np.array([0.0, 1.5, 0.0]), rng),
    ]
    flips = rng.random((N_FRAMES, 2)) < 0.35
    obs, truth = [], []
    for f in range(N_FRAMES):
        ps = tuple(_person(k, people[k][0][f], people[k][1][f], bool(flips[f, k]), rng) for k in range(2))
        obs.append(FrameObservation(index=f, people=ps, timings_ms={}, seconds=0.0))
        truth.append({k: forward_kinematics(people[k][0][f], people[k][1][f])[0] for k in range(2)})
    return obs, truth, flips


@pytest.fixture(scope="module")
def config():
    return job_config("s-det", {"temporal": {"window": 10}})


def _run(stage, obs):
    steps = [stage.step(o) for o in obs]
    smoothed = [a for s in steps for a in s.smoothed] + list(stage.finish())
    return steps, with_smoothed([a for s in steps for a in s.frame.answers], smoothed)


def _errors(answers, which):
    return np.array([getattr(a, which).error_cm for a in answers if getattr(a, which) is not None])


def test_the_trajectory_stays_on_the_true_orientation_where_single_frames_flip(sequence, config):
    obs, truth, flips = sequence
    rig = _rig()
    single = TrajectoryStage(job_config("single"), truth.__getitem__)
    single_err = np.array([a.online.error_cm for o in obs for a in single.step(o).answers])
    _, answers = _run(TemporalStage(config, rig, truth.__getitem__), obs)
    online, smoothed = _errors(answers, "online"), _errors(answers, "smoothed")
    assert len(smoothed) == len(answers) == 2 * N_FRAMES, "every frame gets its smoothed answer"
    # the single-frame choice is off by the turn wherever the turned pose scored best
    assert np.sum(single_err > 20) == flips.sum() > 0
    assert smoothed.max() < 5.0, "the smoothed trajectory never takes the turned pose"
    assert np.median(online) < 5.0
    assert online.mean() < single_err.mean()


def test_each_person_keeps_a_track_and_ids_follow_the_detections(sequence, config):
    obs, truth, _ = sequence
    _, answers = _run(TemporalStage(config, _rig(), truth.__getitem__), obs)
    by_id: dict[int, list] = {}
    for a in answers:
        by_id.setdefault(a.person_id, []).append(a)
    assert sorted(by_id) == [0, 1] and all(len(v) == N_FRAMES for v in by_id.values())
    for pid, rows in by_id.items():
        assert all(r.online.error_cm is not None and r.online.error_cm < 60 for r in rows), pid


def test_a_resumed_stage_gives_the_same_answers_as_an_undisturbed_one(sequence, config):
    obs, truth, _ = sequence
    rig = _rig()
    _, expected = _run(TemporalStage(config, rig, truth.__getitem__), obs)
    first = TemporalStage(config, rig, truth.__getitem__)
    steps = [first.step(o) for o in obs[:17]]
    blob = encode_temporal_state(first.state)
    resumed = TemporalStage(config, rig, truth.__getitem__, decode_temporal_state(blob))
    steps += [resumed.step(o) for o in obs[17:]]
    smoothed = [a for s in steps for a in s.smoothed] + list(resumed.finish())
    got = with_smoothed([a for s in steps for a in s.frame.answers], smoothed)
    key = lambda a: (a.frame_index, a.person_id, a.online.error_cm, a.smoothed.error_cm)  # noqa: E731
    assert [key(a) for a in got] == [key(a) for a in expected]


def test_a_frame_without_the_person_is_bridged_and_a_long_absence_ends_the_track(sequence, config):
    obs, truth, _ = sequence
    rig = _rig()
    gap = [replace(o, people=o.people[:1]) if 10 <= o.index < 13 else o for o in obs]
    _, answers = _run(TemporalStage(config, rig, truth.__getitem__), gap)
    ids = {a.person_id for a in answers}
    assert ids == {0, 1}, "person 1 keeps its id across a 3-frame gap"
    short = job_config("s-det", {"temporal": {"window": 10, "max_gap_frames": 2}})
    _, answers = _run(TemporalStage(short, rig, truth.__getitem__), gap)
    assert {a.person_id for a in answers} == {0, 1, 2}, "after more than max_gap_frames the person is a new track"


def test_stage_two_picks_the_stage_of_the_configuration_and_refuses_the_wrong_checkpoint(config):
    rig = _rig()
    assert isinstance(stage_two(config, rig), TemporalStage)
    assert not isinstance(stage_two(job_config("single"), rig), TemporalStage)
    with pytest.raises(ValueError, match="temporal checkpoint"):
        stage_two(config, rig, None, TrajectoryState())
    with pytest.raises(ValueError, match="no temporal stage"):
        TemporalStage(job_config("single"), rig)
    with pytest.raises(ValueError, match="its own checkpoint"):
        stage_two(job_config("single"), rig, None, TemporalState())


def test_two_people_crossing_keep_their_identities(config):
    """Two people walk towards each other on lines 0.4 m apart and pass; each track stays with its person."""
    rng = np.random.default_rng(11)
    n = 40
    t = np.arange(n) / FPS
    a_roots = np.stack([-1.0 + 1.0 * t, np.full(n, -0.2), np.full(n, 1.3)], 1)
    b_roots = np.stack([1.0 - 1.0 * t, np.full(n, 0.2), np.full(n, 1.3)], 1)
    a_poses, b_poses = np.zeros((n, 13)), np.zeros((n, 13))
    b_poses[:, 0] = np.pi - 0.01  # facing -x, the way person b walks
    obs, truth = [], []
    for f in range(n):
        people = (_person(0, a_poses[f], a_roots[f], False, rng), _person(1, b_poses[f], b_roots[f], False, rng))
        # the detections come in either order, as pre-processing finds them
        if f % 2:
            people = people[::-1]
        obs.append(FrameObservation(index=f, people=people, timings_ms={}, seconds=0.0))
        truth.append(
            {0: forward_kinematics(a_poses[f], a_roots[f])[0], 1: forward_kinematics(b_poses[f], b_roots[f])[0]}
        )
    _, answers = _run(TemporalStage(config, _rig(), truth.__getitem__), obs)
    assert min(np.linalg.norm(a_roots - b_roots, axis=1)) < 0.45, "they do pass each other"
    side = {}
    for a in answers:
        y = float(a.online.root[1])
        side.setdefault(a.person_id, set()).add(y < 0)
    assert sorted(side) == [0, 1] and all(len(v) == 1 for v in side.values()), side
    assert max(a.smoothed.error_cm for a in answers) < 5.0


def test_two_rendered_people_crossing_keep_their_identities(tmp_path, tiny_library_path):
    """Two model figures walk past each other 0.6 m apart (pre-processing merges them for a few frames);
    through the whole job (stage 1 and the List Viterbi) each track stays on its own side."""
    from pathlib import Path

    from services.hypotheses import load_library
    from services.io.sequence import open_sequence
    from services.pipeline.config import LibraryRef
    from services.pipeline.run import run_direct
    from tests.helpers.scenes import write_scene

    root = write_scene(
        Path(tmp_path) / "cross",
        n_frames=18,
        people=2,
        seed=4,
        walks=[((-0.85, -0.3), (0.1, 0.0)), ((0.85, 0.3), (-0.1, 0.0))],
    )
    lib = load_library(tiny_library_path)
    config = job_config(
        "s-det",
        {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}, "verify": {"max_hypotheses": 60}},
        chunk_size=6,
        library=LibraryRef(str(tiny_library_path), lib.content_hash),
    )
    with open_sequence(root) as seq:
        doc = run_direct(seq, config, library=lib)
    side: dict[int, set[bool]] = {}
    for f in doc["frames"]:
        for p in f["people"]:
            side.setdefault(p["id"], set()).add(p["root"][1] < 0)
    assert sorted(side) == [0, 1], "no track lost and started again"
    assert side == {0: {True}, 1: {False}}, side
    first, last = doc["frames"][0]["people"], doc["frames"][-1]["people"]
    assert {p["id"]: p["root"][0] < 0 for p in first} == {0: True, 1: False}
    assert {p["id"]: p["root"][0] < 0 for p in last} == {0: False, 1: True}, "they did cross"


def test_st_det_pred_adapts_texture_and_a_resumed_stage_gives_the_same_answers(tmp_path, tiny_library_path):
    """st-det-pred on a rendered figure: the tracks' textures get known texels from the images, the
    texture state survives the checkpoint, and a stage resumed from it gives the undisturbed answers."""
    from pathlib import Path

    from services.hypotheses import load_library
    from services.io.sequence import open_sequence
    from services.pipeline.config import LibraryRef, job_chunks
    from services.pipeline.frames import sequence_backgrounds
    from services.pipeline.stages import detect_chunk
    from tests.helpers.scenes import write_scene

    root = write_scene(Path(tmp_path) / "walk", n_frames=10, people=1, seed=2)
    lib = load_library(tiny_library_path)
    ref = LibraryRef(str(tiny_library_path), lib.content_hash)
    over = {
        "preprocess": {"warmup_frames": 3, "seed_median_frames": 6},
        "verify": {"max_hypotheses": 40},
        "temporal": {"predictions": 10, "window": 6},
        # adapt from any pose of the trajectory, so that the rule acts on this short scene
        "texture": {"adapt_quantile": 0.99},
    }
    config = job_config("st-det-pred", over, chunk_size=5, library=ref)
    with pytest.raises(ValueError, match="needs the sequence's images"):
        TemporalStage(config, _rig())
    with open_sequence(root) as seq:
        backgrounds = sequence_backgrounds(seq)
        obs = [
            o
            for chunk in job_chunks(seq.indices, config)
            for o in detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, backgrounds, lib)
        ]
        gt = seq.groundtruth.people
        _, expected = _run(stage_two(config, seq.rig, gt, read_frame=seq.read_frame), obs)
        first = stage_two(config, seq.rig, gt, read_frame=seq.read_frame)
        steps = [first.step(o) for o in obs[:6]]
        assert isinstance(first, TemporalStage)
        textures = [t.texture for t in first.state.tracks if t.texture is not None]
        assert textures and any(t.known.any() for t in textures) and textures[0].adaptations > 0
        back = decode_temporal_state(encode_temporal_state(first.state))
        t0 = next(t for t in back.tracks if t.texture is not None).texture
        np.testing.assert_array_equal(t0.var, textures[0].var)
        np.testing.assert_array_equal(t0.part_ll[-1], textures[0].part_ll[-1])
        resumed = stage_two(config, seq.rig, gt, back, read_frame=seq.read_frame)
        steps += [resumed.step(o) for o in obs[6:]]
    smoothed = [a for s in steps for a in s.smoothed] + list(resumed.finish())
    got = with_smoothed([a for s in steps for a in s.frame.answers], smoothed)
    key = lambda a: (a.frame_index, a.person_id, a.online.error_cm, a.log_likelihood)  # noqa: E731
    assert [key(a) for a in got] == [key(a) for a in expected]


def test_st_det_pred_with_settle_frames_adapts_only_from_frames_that_later_frames_settled(tmp_path, tiny_library_path):
    """``texture.settle_frames``: a part's texture is adapted only from poses at least that many frames
    behind the trellis's newest frame (never in a track's first frames), still adapting later on; the
    texture state remembers the candidates and the frames settling them through a checkpoint."""
    from pathlib import Path

    from services.hypotheses import load_library
    from services.io.sequence import open_sequence
    from services.pipeline.config import LibraryRef, job_chunks
    from services.pipeline.frames import sequence_backgrounds
    from services.pipeline.stages import detect_chunk
    from tests.helpers.scenes import write_scene

    settle = 3
    root = write_scene(Path(tmp_path) / "walk", n_frames=10, people=1, seed=2)
    lib = load_library(tiny_library_path)
    over = {
        "preprocess": {"warmup_frames": 3, "seed_median_frames": 6},
        "verify": {"max_hypotheses": 40},
        "temporal": {"predictions": 10, "window": 8},
        "texture": {"adapt_quantile": 0.99, "settle_frames": settle, "history": 2},
    }
    config = job_config("st-det-pred", over, chunk_size=5, library=LibraryRef(str(tiny_library_path), lib.content_hash))
    assert config.texture.remembered == 2 + settle
    with open_sequence(root) as seq:
        backgrounds = sequence_backgrounds(seq)
        obs = [
            o
            for chunk in job_chunks(seq.indices, config)
            for o in detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, backgrounds, lib)
        ]
        stage = stage_two(config, seq.rig, seq.groundtruth.people, read_frame=seq.read_frame)
        assert isinstance(stage, TemporalStage)
        adapted_at: list[tuple[int, int]] = []  # (newest frame, frame adapted from)
        seen: dict[int, int] = {}
        for o in obs:
            stage.step(o)
            for t in stage.state.tracks:
                if t.texture is None:
                    continue
                first = seen.setdefault(t.id, int(o.index))
                assert len(t.texture.frames) <= config.texture.remembered
                if int(o.index) - first < settle:
                    assert t.texture.adaptations == 0 and not t.texture.known.any(), "adapted before settling"
                adapted_at += [(int(o.index), int(f)) for f in t.texture.last_adapted if f >= 0]
        assert adapted_at, "never adapted"
        assert all(newest - f >= settle for newest, f in adapted_at), adapted_at
        back = decode_temporal_state(encode_temporal_state(stage.state))
        for a, b in zip(back.tracks, stage.state.tracks, strict=True):
            if b.texture is not None:
                assert a.texture is not None and len(a.texture.part_ll) == len(b.texture.part_ll)
                np.testing.assert_array_equal(a.texture.frames, b.texture.frames)
