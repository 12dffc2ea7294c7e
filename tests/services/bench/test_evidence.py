"""``bench evidence``: the stored form's sizes and times, on a small scene with the tiny library."""

import pytest

from services.bench.evidence import bench_evidence
from services.cli import main
from services.jobs.configure import resolve_config
from tests.helpers.scenes import write_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("evidence") / "seq", n_frames=12, people=1, seed=3)


def test_the_report_accounts_for_every_stored_byte(scene, tiny_library_path):
    config = resolve_config("single", {"verify": {"max_hypotheses": 40}}, chunk_size=2, library=str(tiny_library_path))
    seen = []
    report = bench_evidence([scene], config, frames=2, progress=seen.append)
    doc = report.document
    assert (doc["frames"], doc["person_frames"], seen) == (2, 2, [2])
    b = doc["bytes_per_person_frame"]
    assert b["payload"] > 0 and b["edges_masks"] > 0 and b["arrays"] > 0
    assert b["edges_masks"] + b["arrays"] < b["data"]  # the rest is the archive's own headers
    assert b["colour_png"] > b["edges_masks"]  # what storing the colours would have added
    ms = doc["ms_per_frame"]
    assert set(ms) == {"encode", "decode", "read_images", "observations", "preprocess"}
    assert all(v > 0 for v in ms.values())
    assert report.lines[0] == "1 sequence(s), 2 frames, 2 person-frames"
    with pytest.raises(ValueError, match="needs a library"):
        bench_evidence([scene], resolve_config("single"), frames=2)


def test_the_command_refuses_bad_input_in_one_line(scene, tmp_path, capsys):
    assert main(["bench", "evidence", "--data", str(scene), "--library", str(tmp_path), "--frames", "0"]) == 2
    assert "--frames must be at least 1" in capsys.readouterr().err
    out = tmp_path / "e.json"
    code = main(["bench", "evidence", "--data", str(tmp_path / "none"), "--library", str(tmp_path), "--json", str(out)])
    assert code == 2 and not out.exists()
    assert "no such file or directory" in capsys.readouterr().err
