"""The pure stages of a job, without database or broker: stage 1 per chunk, stage 2 per frame, the result."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from services.hypotheses import load_library
from services.io.records import decode_observation, decode_state, encode_observation, encode_state
from services.io.sequence import open_sequence
from services.pipeline.config import LibraryRef, job_chunks, job_config
from services.pipeline.frames import sequence_backgrounds
from services.pipeline.records import FrameEvaluation, FrameObservation, Hypotheses, TrajectoryState
from services.pipeline.result import build_result
from services.pipeline.run import run_direct
from services.pipeline.stages import TrajectoryStage, detect_chunk, trajectory_step
from services.verify import Measurer, normalised_rgb, observations, score, verify
from tests.helpers.scenes import write_scene

CHEAP = {
    "preprocess": {"warmup_frames": 3, "seed_median_frames": 6},
    "verify": {"max_hypotheses": 60},
    "keep_candidates": 60,
}


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene(tmp_path_factory.mktemp("stages") / "seq", n_frames=12, people=2, seed=3)


@pytest.fixture(scope="module")
def config(tiny_library_path):
    lib = load_library(tiny_library_path)
    return job_config("single", CHEAP, chunk_size=2, library=LibraryRef(str(tiny_library_path), lib.content_hash))


@pytest.fixture(scope="module")
def stage1(scene, config, tiny_library_path) -> list[FrameObservation]:
    lib = load_library(tiny_library_path)
    out = []
    with open_sequence(scene) as seq:
        # the first two chunks of twelve frames (the background is the median over all twelve)
        for chunk in job_chunks(seq.indices, config)[:2]:
            out.extend(
                detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, sequence_backgrounds(seq), lib)
            )
    return out


def test_stage_one_gives_a_record_per_frame_with_verified_hypotheses_and_evidence(scene, config, stage1):
    assert [o.index for o in stage1] == list(range(4))
    assert [len(o.people) for o in stage1] == [2, 2, 2, 2]
    with open_sequence(scene) as seq:
        for obs in stage1:
            assert obs.candidate_count == sum(p.candidates.total for p in obs.people) > 0
            for p in obs.people:
                h = p.hypotheses
                assert 0 < len(h) <= config.verify.keep and len(p.candidates) <= config.keep_candidates
                assert np.all(np.diff(h.log_likelihood) <= 0), "best first"
                assert h.part_log_likelihood.shape == (len(h), 3) and h.poses.shape == (len(h), 13)
                assert np.all((h.candidate_rank >= 0) & (h.candidate_rank < config.verify.max_hypotheses))
                assert len(set(h.candidate_rank.tolist())) == len(h)
                assert h.stats.hypotheses == min(p.candidates.total, config.verify.max_hypotheses)
                assert p.evidence is not None and len(p.evidence.views) == 3
                for v in p.evidence.views:
                    a0, b0, w, h_ = v.window
                    u0, v0, bw, bh = v.bbox
                    assert v.edges.shape == v.mask.shape == (bh, bw) and v.mask.any() and v.edges.any()
                    assert a0 <= u0 and b0 <= v0 and a0 + w >= u0 + bw and b0 + h_ >= v0 + bh
                    cam = seq.rig.cameras[seq.rig.names.index(v.camera)]
                    assert a0 >= 0 and b0 >= 0 and a0 + w <= cam.width and b0 + h_ <= cam.height


def test_observation_records_round_trip_through_their_stored_form(stage1):
    for obs in stage1:
        payload, data = encode_observation(obs)
        back = decode_observation(payload, data)
        assert back.index == obs.index and back.seconds == obs.seconds and dict(back.timings_ms) == obs.timings_ms
        for a, b in zip(obs.people, back.people, strict=True):
            assert (a.id, a.height_m, a.n_voxels, a.views) == (b.id, b.height_m, b.n_voxels, b.views)
            for name in ("position", "lower", "upper"):
                assert np.array_equal(getattr(a, name), getattr(b, name))
            for name in ("poses", "roots", "scores"):
                assert np.array_equal(getattr(a.candidates, name), getattr(b.candidates, name))
            assert a.candidates.total == b.candidates.total
            for name in (
                "poses",
                "roots",
                "log_likelihood",
                "part_log_likelihood",
                "shape_distance",
                "cameras",
                "candidate_rank",
            ):
                x, y = getattr(a.hypotheses, name), getattr(b.hypotheses, name)
                assert x.dtype == y.dtype and np.array_equal(x, y), name
            assert a.hypotheses.stats == b.hypotheses.stats
            assert np.array_equal(a.evidence.position, b.evidence.position)
            for u, v in zip(a.evidence.views, b.evidence.views, strict=True):
                assert (u.camera, u.bbox, u.window, u.scale, u.visible) == (
                    v.camera,
                    v.bbox,
                    v.window,
                    v.scale,
                    v.visible,
                )
                for name in ("edges", "mask"):
                    assert np.array_equal(getattr(u, name), getattr(v, name)), name


def test_a_hypothesis_scores_identically_against_the_stored_evidence(scene, config, stage1):
    """What the trajectory stage reads back verifies exactly as stage 1 verified."""
    measurer = Measurer(config.verify)
    with open_sequence(scene) as seq:
        rig = seq.rig
    for obs in stage1:
        payload, data = encode_observation(obs)
        for p in decode_observation(payload, data).people:
            # every verified candidate is kept here (keep_candidates = max_hypotheses): verify them again
            assert p.candidates.total >= len(p.candidates) == config.verify.max_hypotheses
            verified = verify(
                observations(p.evidence, rig, config.verify),
                p.candidates.poses,
                p.candidates.roots,
                config.likelihoods,
                config.verify,
                measurer,
            )
            again = Hypotheses.from_verified(verified, config.verify.keep)
            h = p.hypotheses
            assert np.array_equal(again.candidate_rank, h.candidate_rank)
            assert np.array_equal(again.log_likelihood, h.log_likelihood)
            assert np.array_equal(again.part_log_likelihood, h.part_log_likelihood)
            # and one at a time (another batching of the renderer) to rounding
            one = score(
                measurer.measure(observations(p.evidence, rig, config.verify), h.poses[:1], h.roots[:1]),
                config.likelihoods,
            )
            assert one[0][0] == pytest.approx(h.log_likelihood[0], rel=1e-12, abs=1e-12)


def test_the_colours_for_texture_come_from_the_frame_images(scene, config, stage1):
    with open_sequence(scene) as seq:
        obs = stage1[1]
        images = {c: seq.read_frame(c, obs.index) for c in seq.cameras}
        for p in obs.people:
            views = observations(p.evidence, seq.rig, config.verify, images)
            assert [o.image is not None for o in views] == [True] * len(views) and views
            for o in views:
                a0, b0, w, h = o.window
                expected = normalised_rgb(images[seq.rig.names[o.camera_index]])[b0 : b0 + h, a0 : a0 + w]
                assert np.array_equal(o.image, expected)
            assert all(o.image is None for o in observations(p.evidence, seq.rig, config.verify))


def test_without_a_library_stage_one_finds_people_only(scene):
    config = job_config("single", CHEAP, chunk_size=2)
    with open_sequence(scene) as seq:
        obs = detect_chunk(seq.read_frame, seq.rig, [0, 1], seq.indices, config, sequence_backgrounds(seq))
    assert [o.index for o in obs] == [0, 1]
    for o in obs:
        assert o.candidate_count == 0 and len(o.people) == 2
        assert all(len(p.hypotheses) == 0 and p.evidence is None for p in o.people)


def test_stage_one_refuses_a_library_the_configuration_does_not_name(scene, config, tiny_library_path):
    lib = load_library(tiny_library_path)
    with open_sequence(scene) as seq, pytest.raises(ValueError, match="exactly when the configuration names one"):
        detect_chunk(
            seq.read_frame, seq.rig, [0], seq.indices, replace(config, library=None, library_hash=None), None, lib
        )


def _truth(scene):
    with open_sequence(scene) as seq:
        gt = seq.groundtruth
        return {i: gt.people(i) for i in seq.indices}


def test_the_trajectory_class_and_the_pure_step_agree(scene, config, stage1):
    truth = _truth(scene)
    stage = TrajectoryStage(config, truth.__getitem__)
    state = TrajectoryState()
    for obs in stage1:
        state, out = trajectory_step(state, obs, config, truth[obs.index])
        pure, wrapped = out.answers, stage.step(obs).answers
        assert [(a.person_id, a.online.error_cm, a.log_likelihood) for a in pure] == [
            (a.person_id, a.online.error_cm, a.log_likelihood) for a in wrapped
        ]
        assert all(np.array_equal(a.online.joints, b.online.joints) for a, b in zip(pure, wrapped, strict=True))
    assert encode_state(state) == encode_state(stage.state)


def test_stage_two_answers_with_the_best_verified_hypothesis_and_keeps_ids(scene, config, stage1):
    truth = _truth(scene)
    stage = TrajectoryStage(config, truth.__getitem__)
    answers = [stage.step(o).answers for o in stage1]
    assert all([a.person_id for a in frame] == [0, 1] for frame in answers)
    for obs, frame in zip(stage1, answers, strict=True):
        for a in frame:
            p = next(q for q in obs.people if np.allclose(q.hypotheses.roots[0], a.online.root))
            assert np.array_equal(a.online.angles, p.hypotheses.poses[0])
            assert a.log_likelihood == p.hypotheses.log_likelihood[0] and a.candidate_count == p.candidates.total
            assert a.online.error_cm is not None and a.root_error_cm is not None and a.smoothed is None
    # the two people stay apart: each track keeps to its true person
    first = {a.person_id: a.online.root for a in answers[0]}
    last = {a.person_id: a.online.root for a in answers[-1]}
    assert all(np.linalg.norm(first[k] - last[k]) < 0.6 for k in first)


def test_stage_two_resumes_from_a_stored_state_with_the_same_answers(scene, config, stage1):
    truth = _truth(scene)
    whole = TrajectoryStage(config, truth.__getitem__)
    expected = [a for o in stage1 for a in whole.step(o).answers]
    first = TrajectoryStage(config, truth.__getitem__)
    got = [a for o in stage1[:2] for a in first.step(o).answers]
    resumed = TrajectoryStage(config, truth.__getitem__, decode_state(encode_state(first.state)))
    got += [a for o in stage1[2:] for a in resumed.step(o).answers]
    assert [(a.frame_index, a.person_id, a.online.error_cm) for a in got] == [
        (a.frame_index, a.person_id, a.online.error_cm) for a in expected
    ]


def test_stage_two_refuses_frames_out_of_order(config, stage1):
    stage = TrajectoryStage(config)
    stage.step(stage1[2])
    with pytest.raises(ValueError, match="ascending order: 1 after 2"):
        stage.step(stage1[1])
    with pytest.raises(ValueError, match="ascending order: 2 after 2"):
        stage.step(stage1[2])


def test_the_result_document_summarises_the_answers(scene, config, stage1):
    truth = _truth(scene)
    stage = TrajectoryStage(config, truth.__getitem__)
    frames = [stage.step(o) for o in stage1]
    answers = [a for f in frames for a in f.answers]
    evaluations = [f.evaluation for f in frames]
    assert all((e.truth, e.answered, e.false_answers) == (2, 2, 0) for e in evaluations)
    # a frame with one true person more than answers (missed) and one answer too many (false) elsewhere
    evaluations.append(FrameEvaluation(4, truth=1, answered=0, false_answers=0))
    doc = build_result(answers, evaluations, [*range(4), 4], config.to_dict(), {"frames": 5}, seconds_total=2.5)
    errors = [a.online.error_cm for a in answers]
    s = doc["summary"]
    assert s["mean_error_cm"] == pytest.approx(np.mean(errors)) and s["std_error_cm"] == pytest.approx(np.std(errors))
    assert s["median_error_cm"] == pytest.approx(np.median(errors))
    assert s["p90_error_cm"] == pytest.approx(np.percentile(errors, 90))
    assert s["under_10cm"] == pytest.approx(np.mean(np.array(errors) < 10))
    assert (s["person_frames_truth"], s["answered"], s["missed"], s["false_answers"]) == (9, 8, 1, 0)
    assert s["miss_rate"] == pytest.approx(1 / 9)
    assert doc["frames"][4]["truth"] == {"people": 1, "answered": 0, "missed": 1, "false_answers": 0}
    assert s["evaluated_person_frames"] == 8 and s["person_frames"] == 8 and s["frames"] == 5
    assert s["seconds_per_triplet"] == pytest.approx(0.5) and s["smoothed_mean_error_cm"] is None
    assert [f["index"] for f in doc["frames"]] == list(range(5)) and doc["frames"][4]["people"] == []
    person = doc["frames"][0]["people"][0]
    assert set(person["joints"]) == {
        "torso",
        "head",
        "l_shoulder",
        "l_elbow",
        "l_wrist",
        "r_shoulder",
        "r_elbow",
        "r_wrist",
    }
    assert len(person["angles"]) == 13 and person["candidates"] > 0


def test_run_direct_is_stage_one_then_stage_two(scene, config, stage1, tiny_library_path):
    truth = _truth(scene)
    stage = TrajectoryStage(config, truth.__getitem__)
    answers = [a for o in stage1 for a in stage.step(o).answers]
    with open_sequence(scene) as seq:
        doc = run_direct(seq, config, library=load_library(tiny_library_path))
    people = [p for f in doc["frames"][:4] for p in f["people"]]
    assert [p["error_cm"] for p in people] == [a.online.error_cm for a in answers]


def test_misses_and_false_answers_are_counted_not_dropped(config, stage1):
    """A true person far from every answer is missed; an answer far from every true person is false."""
    obs = stage1[0]
    far = {0: np.tile([5.0, 5.0, 1.0], (8, 1))}
    _, out = trajectory_step(TrajectoryState(), obs, config, far)
    assert (out.evaluation.truth, out.evaluation.answered, out.evaluation.missed) == (1, 0, 1)
    assert out.evaluation.false_answers == len(obs.people) == 2
    assert all(a.online.error_cm is None for a in out.answers)
    _, out = trajectory_step(TrajectoryState(), obs, config, {})
    assert (out.evaluation.truth, out.evaluation.missed, out.evaluation.false_answers) == (0, 0, 2)
    _, out = trajectory_step(TrajectoryState(), obs, config, None)
    assert out.evaluation is None
