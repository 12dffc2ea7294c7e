import json

import pytest

from services.cli import main
from tests.services.preprocess.scenes import Walker, make_scene


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    walker = Walker((-0.6, -0.4, 1.2), (0.2, 0.3, 1.2), (40, 60, 170))
    make_scene([walker], 5, seed=21).write(root / "seq_a")
    # without background frames: people walking fast enough for the median of 5 frames to lose them
    fast = [
        Walker((-1.4, -0.8, 1.2), (0.4, 0.6, 1.2), (40, 60, 170)),
        Walker((0.5, 0.8, 1.15), (1.6, -0.9, 1.15), (30, 150, 60)),
    ]
    make_scene(fast, 5, seed=22).write(root / "seq_b", backgrounds=False)
    return root


def test_bench_preprocess_prints_and_writes_the_figures(data, tmp_path, capsys):
    out = tmp_path / "figures.json"
    assert main(["bench", "preprocess", "--data", str(data), "--json", str(out), "--set", "chunk_frames=5"]) == 0
    printed = capsys.readouterr().out
    assert "det.rate" in printed and "IoU impr" in printed and "ms/trip" in printed
    assert "seq_a" in printed and "seq_b" in printed
    doc = json.loads(out.read_text())
    assert doc["config"]["chunk_frames"] == 5 and doc["match_radius_m"] == 0.5
    rows = {r["sequence"]: r for r in doc["rows"]}
    a, b = rows["seq_a"], rows["seq_b"]
    assert a["frames"] == 5 and a["cameras"] == 3 and a["true_people"] == 5
    assert a["detection_rate"] == 1.0 and a["false_positives"] == 0
    assert a["root_error_cm"]["mean"] < 10.0 and a["root_error_xy_cm"]["mean"] < 6.0
    assert a["mask_iou_improved"] > 0.8 and a["mask_iou_raw"] > 0.8
    assert a["ms_per_triplet"] > 0 and a["cpu_ms_per_triplet"] > 0
    assert b["true_people"] == 10 and b["detection_rate"] >= 0.9 and b["false_positives"] <= 1
    pooled = doc["all"]
    assert pooled["sequence"] == "all (2)" and pooled["frames"] == 10 and pooled["true_people"] == 15
    matched = round(a["detection_rate"] * 5) + round(b["detection_rate"] * 10)
    assert pooled["detection_rate"] == pytest.approx(matched / 15)
    assert pooled["false_positives"] == a["false_positives"] + b["false_positives"]
    assert pooled["ms_per_triplet"] == pytest.approx((a["ms_per_triplet"] + b["ms_per_triplet"]) / 2)
    root = (
        a["root_error_cm"]["mean"] * round(a["detection_rate"] * 5)
        + b["root_error_cm"]["mean"] * round(b["detection_rate"] * 10)
    ) / matched
    assert pooled["root_error_cm"]["mean"] == pytest.approx(root)
    assert any(line.startswith("all (2)") for line in printed.splitlines())


def test_bench_preprocess_runs_on_a_single_sequence_and_its_frames_option(data, capsys):
    assert main(["bench", "preprocess", "--data", str(data / "seq_a"), "--frames", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:3] == ["seq_a", "2", "3"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--data", "/nonexistent/folder"], "no such file or directory"),
        (["--set", "voxel_size=0.02"], "unknown preprocess parameter"),
        (["--set", "voxel_size_m"], "expected KEY=VALUE"),
        (["--set", "voxel_size_m=2"], "voxel_size_m must be between"),
        (["--frames", "0"], "--frames must be at least 1"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(data, tmp_path, capsys, argv, message):
    if argv[0] != "--data":
        argv = ["--data", str(data), *argv]
    assert main(["bench", "preprocess", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("posetrellis bench: error: ") and message in err[0]


def test_a_folder_without_sequences_is_refused(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["bench", "preprocess", "--data", str(tmp_path / "empty")]) == 2
    assert "holds no sequence" in capsys.readouterr().err


@pytest.mark.slow
def test_the_pose2sim_demo_is_read_with_its_toml_and_trc(shared_data, tmp_path, capsys):
    demo = shared_data / "multiview" / "pose2sim_demo_singleperson"
    if not demo.is_dir():
        pytest.skip("Pose2Sim demo not in the data folder")
    out = tmp_path / "p2s.json"
    argv = ["bench", "preprocess", "--data", str(demo), "--frames", "3", "--set", "bgs_scale=0.25", "--json", str(out)]
    assert main([*argv, "--pose2sim-background", "extrinsics"]) == 0
    printed = capsys.readouterr().out
    assert "cam01: video 1080x1920, calibration 1088x1920: taken as the calibrated image scaled by 0.9926" in printed
    row = json.loads(out.read_text())["rows"][0]
    assert row["cameras"] == 4 and row["frames"] == 3 and row["size"] == "1080x1920"
    # the balancing person is found next to Pose2Sim's own hips-neck midpoint
    assert row["reference_found_rate"] == 1.0
    assert row["reference"]["torso_mid_cm"]["median"] < 15.0
