"""The ``papf`` configuration: stage 1 keeps the evidence without a library, the particle filter per person
tracks a clean, slowly moving rendered person from the ground truth of the first frame, deterministically,
and resumes from its checkpoint with the same particles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.io.papf import decode_papf_state, decode_stage_blob, encode_papf_state
from services.io.sequence import open_sequence, read_true_poses
from services.io.temporal import encode_temporal_state
from services.pipeline.config import job_chunks, job_config
from services.pipeline.frames import sequence_backgrounds
from services.pipeline.papf import PapfStage, PapfState
from services.pipeline.records import TemporalState
from services.pipeline.run import run_direct
from services.pipeline.stages import detect_chunk
from services.pipeline.temporal import stage_two
from tests.helpers.scenes import write_scene

FRAMES = 6
STATED_ERROR_CM = 5.0
"""The mean error the filter keeps to on the clean slow scene (about 2 cm measured)."""


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_scene(
        tmp_path_factory.mktemp("papf") / "seq",
        n_frames=FRAMES,
        pace=0.1,
        angles=True,
        empty_frames=3,
        walks=[((-0.3, 0.0), (0.01, 0.0))],
    )


@pytest.fixture(scope="module")
def config():
    return job_config("papf", {"papf": {"particles": 40}, "preprocess": {"warmup_frames": 3}})


@pytest.fixture(scope="module")
def stage1(scene, config):
    with open_sequence(scene) as seq:
        out = []
        for chunk in job_chunks(seq.indices, config):
            out.extend(detect_chunk(seq.read_frame, seq.rig, chunk, seq.indices, config, sequence_backgrounds(seq)))
        return out, seq.rig, seq.groundtruth, read_true_poses(scene)


def _run(stage1, config, state=None, frames=None):
    observations, rig, gt, true = stage1
    stage = PapfStage(config, rig, true.people, gt.people, state)
    steps = [stage.step(o) for o in observations[: frames or None] if state is None or o.index > state.last_index]
    return stage, [a for st in steps for a in st.frame.answers], [st.frame.evaluation for st in steps]


def test_stage_one_keeps_the_evidence_without_a_library(stage1, config):
    assert config.stages == ("preprocess", "papf") and config.library is None
    observations = stage1[0]
    assert len(observations) == FRAMES
    assert all(len(o.people) == 1 and o.people[0].evidence is not None for o in observations)
    assert all(len(o.people[0].hypotheses) == 0 for o in observations)


def test_it_tracks_a_clean_slow_person_within_the_stated_error(stage1, config):
    stage, answers, evaluations = _run(stage1, config)
    errors = [a.online.error_cm for a in answers]
    assert len(answers) == FRAMES and all(e is not None for e in errors)
    assert sum(e.answered for e in evaluations) == FRAMES and sum(e.false_answers for e in evaluations) == 0
    assert np.mean(errors) < STATED_ERROR_CM and max(errors) < 2 * STATED_ERROR_CM, errors
    assert all(a.candidate_count == 40 * 4 and np.isfinite(a.log_likelihood) for a in answers)
    assert stage.state.late_inits == 0 and stage.state.uninitialised == 0


def test_the_same_seed_gives_the_same_particles_and_another_seed_others(stage1, config):
    a, ans_a, _ = _run(stage1, config)
    b, ans_b, _ = _run(stage1, config)
    np.testing.assert_array_equal(a.state.tracks[0].particles, b.state.tracks[0].particles)
    assert [x.online.error_cm for x in ans_a] == [x.online.error_cm for x in ans_b]
    c, _, _ = _run(stage1, replace(config, seed=1))
    assert not np.array_equal(a.state.tracks[0].particles, c.state.tracks[0].particles)


def test_a_resumed_stage_draws_the_same_particles_as_an_undisturbed_one(stage1, config):
    whole, answers, _ = _run(stage1, config)
    half, first, _ = _run(stage1, config, frames=3)
    blob = encode_papf_state(half.state)
    state = decode_papf_state(blob)
    assert isinstance(decode_stage_blob(blob), PapfState)
    np.testing.assert_array_equal(state.tracks[0].particles, half.state.tracks[0].particles)
    resumed, rest, _ = _run(stage1, config, state=state)
    assert [a.online.error_cm for a in first + rest] == [a.online.error_cm for a in answers]
    np.testing.assert_array_equal(resumed.state.tracks[0].particles, whole.state.tracks[0].particles)
    # the temporal stage's blobs still read back as its own
    assert isinstance(decode_stage_blob(encode_temporal_state(TemporalState())), TemporalState)


def test_run_direct_is_the_two_stages_and_is_deterministic(scene, stage1, config):
    _, answers, _ = _run(stage1, config)
    with open_sequence(scene) as seq:
        doc = run_direct(seq, config)
    errors = [p["error_cm"] for f in doc["frames"] for p in f["people"]]
    assert errors == [a.online.error_cm for a in answers]
    s = doc["summary"]
    assert s["answered"] == FRAMES and s["missed"] == 0 and s["false_answers"] == 0
    assert doc["config"]["stages"] == ["preprocess", "papf"] and doc["config"]["papf"]["particles"] == 40


def test_without_true_angles_it_is_refused_with_a_message(tmp_path, config):
    seq_dir = write_scene(tmp_path / "seq", n_frames=2)
    with open_sequence(seq_dir) as seq:
        with pytest.raises(ValueError, match=r"no groundtruth_angles\.json; the papf baseline needs it"):
            run_direct(seq, config)
        with pytest.raises(ValueError, match=r"groundtruth_angles\.json"):
            stage_two(config, seq.rig)


def test_stage_two_picks_the_filter_and_refuses_another_checkpoint(stage1, config):
    rig, true = stage1[1], stage1[3]
    assert isinstance(stage_two(config, rig, true_poses=true.people), PapfStage)
    with pytest.raises(ValueError, match="its own checkpoint"):
        stage_two(config, rig, state=TemporalState(), true_poses=true.people)


def test_papf_needs_no_library_and_refuses_one():
    from services.pipeline.config import LibraryRef

    config = job_config("papf", library=LibraryRef("/somewhere", "abc"))
    with pytest.raises(ValueError, match="uses no exemplar library"):
        config.check_available()
    job_config("papf").check_available()


def test_a_person_lost_for_long_continues_from_their_dormant_filter_not_from_the_truth(stage1, config):
    """The ground truth starts each person's filter once: when pre-processing loses the person for longer
    than max_gap_frames, the new track takes over the old track's particles."""
    observations, rig, gt, true = stage1
    lost = [o if o.index not in (2, 3) else replace(o, people=()) for o in observations]
    cfg = replace(config, papf=replace(config.papf, max_gap_frames=1))
    stage = PapfStage(cfg, rig, true.people, gt.people)
    steps = [stage.step(o) for o in lost]
    ids = [a.person_id for st in steps for a in st.frame.answers]
    assert ids == [0, 0, 1, 1]  # a new track after the gap
    s = stage.state
    assert s.handovers == 1 and s.late_inits == 0 and s.started == (0,) and s.uninitialised == 0
    errors = [a.online.error_cm for st in steps for a in st.frame.answers]
    assert all(e is not None for e in errors) and max(errors) < 2 * STATED_ERROR_CM, errors
    # the old track's filter went over to the new one: one filter, not two
    assert [t.id for t in s.tracks if t.particles is not None] == [1]
    back = decode_papf_state(encode_papf_state(s))
    assert (back.handovers, back.started, back.late_inits) == (1, (0,), 0)


def test_a_person_split_into_a_new_track_keeps_their_live_filter(stage1, config):
    """Pre-processing's tracks jump (here: every step is longer than ``track.max_step_m``) while the old
    track is still live: the new track takes over the old one's particles instead of answering nothing."""
    observations, rig, gt, true = stage1
    cfg = replace(config, track=replace(config.track, max_step_m=1e-6))
    stage = PapfStage(cfg, rig, true.people, gt.people)
    steps = [stage.step(o) for o in observations]
    ids = [a.person_id for st in steps for a in st.frame.answers]
    new_tracks = len(set(ids)) - 1
    assert len(ids) == FRAMES and new_tracks >= 2, ids  # the voxel root stays put in some frames
    s = stage.state
    assert s.handovers == new_tracks and s.uninitialised == 0 and s.started == (0,)
    errors = [a.online.error_cm for st in steps for a in st.frame.answers]
    assert all(e is not None for e in errors) and max(errors) < 2 * STATED_ERROR_CM, errors
    assert [t.id for t in s.tracks if t.particles is not None] == [ids[-1]]
    # beyond takeover_m the filter stays with its track and the new track has none
    far = replace(cfg, papf=replace(cfg.papf, takeover_m=0.0))
    stage = PapfStage(far, rig, true.people, gt.people)
    for o in observations:
        stage.step(o)
    assert stage.state.handovers == 0 and stage.state.uninitialised == FRAMES - ids.count(ids[0])
