"""Stage 1 reports its progress after every frame of a chunk."""

from __future__ import annotations

from services.io.sequence import load_sequence
from services.pipeline.config import job_config
from services.pipeline.stages import detect_chunk
from tests.helpers.scenes import write_scene


def test_detect_chunk_reports_each_frame(tmp_path):
    seq = load_sequence(write_scene(tmp_path / "s", n_frames=3))
    calls: list[int] = []
    out = detect_chunk(seq.read_frame, seq.rig, seq.indices, seq.indices, job_config("single"), progress=calls.append)
    assert calls == [1, 2, 3] and [o.index for o in out] == seq.indices


def test_detect_frames_yields_the_chunk_frame_by_frame_with_each_frames_own_time(tmp_path):
    from services.io.records import encode_observation
    from services.pipeline.stages import detect_frames

    seq = load_sequence(write_scene(tmp_path / "s", n_frames=4, people=2, seed=1))
    config = job_config("single", {"preprocess": {"warmup_frames": 2}}, chunk_size=2)
    whole = detect_chunk(seq.read_frame, seq.rig, seq.indices[2:], seq.indices, config)
    frames = list(detect_frames(seq.read_frame, seq.rig, seq.indices[2:], seq.indices, config))
    assert [o.index for o in frames] == [o.index for o in whole] == seq.indices[2:]
    # the same records (as stored), but each frame's own seconds; detect_chunk spreads the chunk's evenly
    for a, b in zip(frames, whole, strict=True):
        assert encode_observation(a)[1] == encode_observation(b)[1] and len(a.people) == len(b.people)
    assert all(o.seconds > 0 for o in frames) and len({o.seconds for o in whole}) == 1
    assert sum(o.seconds for o in frames) <= sum(o.seconds for o in whole) + 1.0
