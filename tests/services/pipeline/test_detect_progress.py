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
