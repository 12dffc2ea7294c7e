import json

import cv2
import numpy as np
import pytest

from services.calibration.convert import rig_to_toml
from services.cli import main
from services.geometry.camera import Camera, Rig
from services.io.pose2sim import import_pose2sim, match_cameras
from services.io.sequence import load_sequence
from services.io.trc import read_trc
from tests.services.io.test_trc import trc_text

DEMO = "multiview/pose2sim_demo_singleperson"


def camera(name, x):
    return Camera.look_at(name, (x, -3.0, 1.5), (0.0, 0.0, 1.0), width=136, height=240, fx=150.0)


def write_video(path, width, height, n=5, fps=30):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
    for i in range(n):
        img = np.full((height, width, 3), 40 * i, np.uint8)
        vw.write(img)
    vw.release()


@pytest.fixture
def project(tmp_path, rng):
    """A Pose2Sim-like project: cameras cam_01, cam_02 in the TOML, videos cam01 (134 wide: rescaled) and cam02."""
    root = tmp_path / "p2s"
    (root / "calibration").mkdir(parents=True)
    (root / "videos").mkdir()
    (root / "pose-3d").mkdir()
    (root / "Config.toml").write_text("[project]\nframe_rate = 'auto'\n")
    rig = Rig(cameras=(camera("cam_01", -1.0), camera("cam_02", 1.0)), fps=None)
    (root / "calibration" / "Calib.toml").write_text(rig_to_toml(rig))
    write_video(root / "videos" / "cam01.avi", 134, 240)  # even: MJPG rounds widths
    write_video(root / "videos" / "cam02.avi", 136, 240, n=6)
    (root / "pose-3d" / "trial.trc").write_text(trc_text(rng.normal(size=(5, 2, 3)), ["Neck", "RWrist"]))
    return root


def test_match_cameras_by_name_then_number():
    assert match_cameras(["cam_01", "cam_02"], ["cam02", "cam01"]) == {"cam_01": "cam01", "cam_02": "cam02"}
    assert match_cameras(["1", "cam_2"], ["view-01", "view2"]) == {"1": "view-01", "cam_2": "view2"}
    with pytest.raises(ValueError, match="no video for cam_03; no camera for cam04"):
        match_cameras(["cam_01", "cam_03"], ["cam01", "cam04"])


def test_import_names_cameras_as_videos_and_fits_the_narrower_one(project, tmp_path):
    result = import_pose2sim(project, tmp_path / "seq")
    seq = load_sequence(tmp_path / "seq")  # inspect refuses no size any more
    try:
        assert list(seq.rig.names) == ["cam01", "cam02"] and seq.indices == list(range(5)) and seq.rig.fps == 30
        narrow = seq.rig["cam01"]
        assert narrow.size == (134, 240) and seq.rig["cam02"].size == (136, 240)
        s = 134 / 136
        assert narrow.K[0, 0] == pytest.approx(150 * s)
        cy = camera("cam_01", -1.0).K[1, 2]
        assert narrow.K[1, 2] == pytest.approx((cy + 0.5) * (236 / 240) - 0.5 + 2)  # 236 rows, 2 rows of padding
        np.testing.assert_allclose(narrow.R, camera("cam_01", -1.0).R, atol=1e-12)
        assert seq.read_frame("cam01", 0).shape == (240, 134, 3)
    finally:
        seq.close()
    doc = json.loads((tmp_path / "seq" / "import.json").read_text())
    assert [c["calibration_name"] for c in doc["cameras"]] == ["cam_01", "cam_02"]
    assert "scaled by 0.9853 and padded 2 rows top, 2 bottom" in doc["cameras"][0]["size_change"]
    assert doc["cameras"][1]["size_change"] is None and doc["reference"] == "reference/trial.trc"
    assert "videos have 5, 6 frames; the sequence uses the first 5" in result.notes
    assert read_trc(tmp_path / "seq" / "reference" / "trial.trc").markers == ("Neck", "RWrist")
    assert not (tmp_path / "seq" / "groundtruth.json").exists()


def test_import_refuses_a_mismatch_that_is_no_rescaling_and_leaves_nothing(project, tmp_path):
    write_video(project / "videos" / "cam01.avi", 120, 240)
    with pytest.raises(ValueError, match=r"video 120x240 against calibration 136x240 would need 0 columns and 28 rows"):
        import_pose2sim(project, tmp_path / "seq")
    assert not (tmp_path / "seq").exists() and not list(tmp_path.glob(".seq.*"))


def test_import_cli_prints_the_decisions_and_refuses_in_one_line(project, tmp_path, capsys):
    assert main(["import", "pose2sim", str(project), "--out", str(tmp_path / "seq")]) == 0
    out = capsys.readouterr().out
    assert "camera cam_01 -> videos/cam01.avi (as cam01): video 134x240, calibration 136x240" in out
    assert "1 camera(s) fitted to a video of another size" in out
    assert main(["import", "pose2sim", str(project), "--out", str(tmp_path / "seq")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["import", "pose2sim", str(tmp_path), "--out", str(tmp_path / "other")]) == 2
    assert "not a Pose2Sim project" in capsys.readouterr().err


def test_the_real_demo_becomes_a_sequence(shared_data, tmp_path):
    demo = shared_data / DEMO
    if not demo.is_dir():
        pytest.skip(f"{demo} not found")
    project = import_pose2sim(demo, tmp_path / "seq")
    assert project.calibration.name == "Calib.qca.txt" and project.fps == 60 and project.frames == 100
    changed = {c.name: c.change for c in project.cameras}
    assert set(changed) == {"cam01", "cam02", "cam03", "cam04"}
    assert changed["cam03"] is None and changed["cam04"] is None
    assert (
        "video 1080x1920, calibration 1088x1920" in changed["cam01"]
        and "padded 7 rows top, 7 bottom" in changed["cam01"]
    )
    seq = load_sequence(tmp_path / "seq")
    try:
        assert seq.indices == list(range(100)) and seq.read_frame("cam01", 0).shape == (1920, 1080, 3)
    finally:
        seq.close()
