"""``bench temporal``: the three configurations on one stage 1, on a small scene with the tiny library."""

import json

import numpy as np
import pytest

from services.bench.temporal import bench_temporal, data_kind
from services.cli import main
from tests.helpers.scenes import write_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("temporal") / "seq", n_frames=8, people=1, seed=5)


def test_every_configuration_runs_on_the_same_observations_and_counts_misses(scene, tiny_library_path):
    report = bench_temporal(
        [scene],
        tiny_library_path,
        temporal={"n_best": 20, "predictions": 10, "window": 4},
        sweep={"hypothesis_angle_std_deg": [5.0]},
        frames=6,
        progress=False,
    )
    doc = report.document
    labels = ["single", "s-det", "s-det-pred", "s-det-pred hypothesis_angle_std_deg=5.0"]
    assert list(doc["summary"]) == labels and doc["frames"] == 6
    for label in labels:
        s = doc["summary"][label]
        assert s["person_frames_truth"] == 6 and s["answered"] + s["missed"] == 6
        assert s["seconds_per_triplet"] >= doc["stage1_seconds_per_triplet"] > 0
        errors = [e for e in doc["errors"][label]["online"] if e is not None]
        assert s["online"]["n"] == len(errors) and s["online"]["mean"] == pytest.approx(np.mean(errors))
    assert doc["summary"]["single"]["smoothed"]["n"] == 0, "single has no smoothed answers"
    assert doc["summary"]["s-det"]["smoothed"]["n"] == doc["summary"]["s-det"]["online"]["n"]
    assert doc["data_kinds"] == ["unlabelled"] == [data_kind(scene)]
    assert any(line.startswith("s-det-pred hypothesis_angle_std_deg=5.0") for line in report.lines)


def test_the_command_writes_its_json_and_refuses_bad_input(scene, tiny_library_path, tmp_path, capsys):
    out = tmp_path / "t.json"
    argv = ["bench", "temporal", "--data", str(scene), "--library", str(tiny_library_path), "--configs", "single,s-det"]
    assert main([*argv, "--frames", "3", "--no-progress", "--set", "n_best=5", "--json", str(out)]) == 0
    assert list(json.loads(out.read_text())["summary"]) == ["single", "s-det"]
    capsys.readouterr()
    assert main([*argv, "--frames", "1"]) == 2
    assert "--frames must be at least 2" in capsys.readouterr().err
    assert (
        main(["bench", "temporal", "--data", str(scene), "--library", str(tiny_library_path), "--configs", "papf"]) == 2
    )
    assert "bench temporal compares single, s-det, s-det-pred and st-det-pred" in capsys.readouterr().err
    assert main([*argv, "--sweep", "window"]) == 2
    assert "--sweep expects KEY=V1,V2" in capsys.readouterr().err
