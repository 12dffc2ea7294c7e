"""``posetrellis fit motion`` on real training clips, and its refusal of benchmark clips."""

from __future__ import annotations

import pytest

from services.cli import main
from services.io.motion_model import read_motion_model
from services.temporal.training import training_clip_paths

CLIPS = ["dataset-2_wave-left-hand_active_001.bvh", "02_01.amc"]


def test_fit_motion_writes_the_model_with_provenance(shared_data, tmp_path, capsys):
    out = tmp_path / "motion.json"
    argv = ["fit", "motion", "--data", str(shared_data), "--fps", "20", "--out", str(out), "--rates", "10,20"]
    for c in CLIPS:
        argv += ["--clip", c]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "fitted on 2 training clips" in printed and "arm std per frame (deg)" in printed
    assert "random walk (alpha 1)" in printed
    m = read_motion_model(out)
    prov = m.provenance
    assert m.fps == 20.0 and sorted(p.split("/")[-1] for p in prov["clips"]) == sorted(CLIPS)
    assert prov["frames"] == 120 + 57 and prov["changes"] == 119 + 56
    assert prov["command"].startswith("posetrellis fit motion") and "--clip 02_01.amc" in prov["command"]
    assert prov["fps_study"]["fps"] == [10.0, 20.0]
    assert 1.0 < m.exponents["arm"] < 2.5


def test_benchmark_and_unknown_clips_are_refused(tmp_path, capsys):
    (tmp_path / "mocap").mkdir()
    out = tmp_path / "motion.json"
    argv = ["fit", "motion", "--data", str(tmp_path), "--fps", "20", "--out", str(out)]
    assert main([*argv, "--clip", "01_01.amc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "01_01.amc is a benchmark clip" in err[0]
    assert main([*argv, "--clip", "nothing.bvh"]) == 2
    assert "not a training clip" in capsys.readouterr().err
    assert main([*argv, "--rates", "10,x"]) == 2
    assert "--rates must be comma-separated" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ValueError, match="missing"):
        training_clip_paths(tmp_path, ["02_01.amc"])
    with pytest.raises(ValueError, match="no such folder"):
        training_clip_paths(tmp_path / "nowhere")


def test_the_help_names_the_default_study_rates(capsys):
    from services.temporal.training import DEFAULT_RATES

    with pytest.raises(SystemExit):
        main(["fit", "motion", "--help"])
    rates = ",".join(f"{r:g}" for r in DEFAULT_RATES)
    assert f"default {rates};" in " ".join(capsys.readouterr().out.split())
