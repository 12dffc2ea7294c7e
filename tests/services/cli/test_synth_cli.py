import json

import numpy as np
import pytest

from services.cli import main
from services.geometry.rigs import default_rig
from services.io.sequence import load_sequence
from tests.services.motion.samples import LEFT_ARM_UP, REST, frame, simple_bvh


def _one_line_error(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("posetrellis synth: error:")
    return err[0]


def test_smoke_preset_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["synth", "--preset", "smoke", "--out", str(out), "--seconds", "0.3", "--quiet"]) == 0
    assert "wrote 1 sequence(s), 6 frames" in capsys.readouterr().out
    seq = load_sequence(out / "smoke_000")
    assert seq.n_frames == 6 and seq.has_masks
    assert main(["inspect", str(out / "smoke_000")]) == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--preset", "nope"], "unknown preset 'nope'"),
        (["--preset", "smoke", "--seconds", "-1"], "--seconds must be a positive number"),
        (["--preset", "smoke", "--people", "0"], "--people must be between 1 and 6"),
        (["--preset", "smoke", "--rig", "missing.json"], "--rig missing.json: no such file"),
        (["--preset", "smoke", "--mocap", "nowhere"], "--mocap nowhere: no such folder"),
        (["--preset", "station12", "--data", "nowhere"], "--data nowhere: no such folder"),
        (["--preset", "train", "--kind", "honest"], "unknown --kind 'honest'; kinds are capture, model"),
        (["--preset", "smoke", "--kind", "capture"], "--kind capture needs motion capture"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    assert main(["synth", "--out", str(out), "--quiet", *args]) == 2
    assert message in _one_line_error(capsys)
    assert not out.exists() or list(out.iterdir()) == []


def test_rig_file_without_fps_replaces_the_cameras(tmp_path):
    rig = default_rig().to_dict()
    del rig["fps"]
    rig["cameras"] = rig["cameras"][:2]
    (tmp_path / "rig.json").write_text(json.dumps(rig))
    out = tmp_path / "out"
    code = main(
        [
            "synth",
            "--preset",
            "smoke",
            "--out",
            str(out),
            "--rig",
            str(tmp_path / "rig.json"),
            "--seconds",
            "0.2",
            "--quiet",
        ]
    )
    assert code == 0
    seq = load_sequence(out / "smoke_000")
    assert seq.cameras == ["cam0", "cam1"] and seq.rig.fps == 20.0


def test_mocap_folder_makes_one_sequence_per_file_with_several_people(tmp_path):
    mocap = tmp_path / "mocap"
    mocap.mkdir()
    frames = [REST] * 3 + [LEFT_ARM_UP] * 3 + [frame(Hips=(0.0, 45.0, 0.0))] * 3
    (mocap / "wave_a.bvh").write_text(simple_bvh(frames, frame_time=0.05))
    (mocap / "notes.txt").write_text("not motion")
    out = tmp_path / "out"
    assert (
        main(["synth", "--preset", "station12", "--out", str(out), "--mocap", str(mocap), "--people", "2", "--quiet"])
        == 0
    )
    assert [p.name for p in out.iterdir()] == ["wave_a"]
    seq = load_sequence(out / "wave_a")
    assert seq.n_frames == 9
    assert sorted(seq.groundtruth.people(4)) == [0, 1]
    angles = json.loads((out / "wave_a" / "groundtruth_angles.json").read_text())
    # the file's raised left arm is the model's: abduction of about 180 degrees in frames 3..5
    phi = [np.rad2deg(f["people"][0]["angles"][3]) for f in angles["frames"]]
    assert min(phi[3:6]) > 170 and max(phi[:3]) < 10
    masks = [seq.read_mask(c, 4) for c in seq.cameras]
    labels = {int(v) for m in masks for v in np.unique(np.asarray(m, dtype=np.uint8))}
    assert labels <= {0, 1}


def test_broken_motion_file_is_an_error_and_leaves_nothing(tmp_path, capsys):
    mocap = tmp_path / "mocap"
    mocap.mkdir()
    (mocap / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    out = tmp_path / "out"
    assert main(["synth", "--preset", "smoke", "--out", str(out), "--mocap", str(mocap), "--quiet"]) == 2
    assert "broken.bvh" in _one_line_error(capsys)
    assert not out.exists() or list(out.iterdir()) == []
