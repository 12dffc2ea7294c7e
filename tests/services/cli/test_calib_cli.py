import json

import cv2
import numpy as np
import pytest

from services.calibration.convert import read_qca, rig_to_toml, write_easymocap
from services.cli import main
from services.io.calibration import read_calibration
from services.io.files import FormatError
from tests.services.calibration.test_convert import EASY_EXTRI, EASY_INTRI, QCA, assert_rigs_equal, make_rig
from tests.services.calibration.test_intrinsics import K_TRUE, render_views


def one_error_line(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("posetrellis calib: error: "), err[0]
    for needle in needles:
        assert needle in err[0], err[0]
    return err[0]


# -- convert ---------------------------------------------------------------------------------------
def test_convert_toml_with_fps(rng, tmp_path, capsys):
    rig = make_rig(rng)
    (tmp_path / "calib.toml").write_text(rig_to_toml(rig))
    out = tmp_path / "seq" / "calibration.json"
    assert main(["calib", "convert", str(tmp_path / "calib.toml"), "--fps", "25", "--out", str(out)]) == 0
    back = read_calibration(out)
    assert back.fps == 25.0
    assert_rigs_equal(rig, back)
    printed = capsys.readouterr().out
    assert "3 cameras, 25 fps" in printed and "cam3: 704x480" in printed


def test_convert_without_fps_writes_none_and_says_so(rng, tmp_path, capsys):
    write_easymocap(make_rig(rng), tmp_path / "intri.yml", tmp_path / "extri.yml")
    out = tmp_path / "calibration.json"
    assert main(["calib", "convert", str(tmp_path / "intri.yml"), "--out", str(out)]) == 0
    assert "no fps (pass --fps" in capsys.readouterr().out
    assert "fps" not in json.loads(out.read_text())
    with pytest.raises(FormatError, match='"fps" is missing'):
        read_calibration(out)
    assert len(read_calibration(out, require_fps=False)) == 3


def test_convert_easymocap_with_extri_and_size(tmp_path, capsys):
    (tmp_path / "i.yml").write_text(EASY_INTRI)
    (tmp_path / "e.yml").write_text(EASY_EXTRI)
    out = tmp_path / "calibration.json"
    args = ["calib", "convert", str(tmp_path / "i.yml"), "--extri", str(tmp_path / "e.yml"), "--out", str(out)]
    assert main(args) == 2
    one_error_line(capsys, "has no image size", "--width and --height")
    assert not out.exists()
    assert main([*args, "--width", "1920", "--height", "1080", "--fps", "30"]) == 0
    rig = read_calibration(out)
    assert rig.names == ["1", "2"] and rig.cameras[1].size == (1920, 1080)


def test_convert_qualisys(shared_data, tmp_path):
    out = tmp_path / "calibration.json"
    assert main(["calib", "convert", str(shared_data / QCA), "--fps", "60", "--out", str(out)]) == 0
    assert_rigs_equal(read_calibration(out), read_qca(shared_data / QCA, fps=60))


@pytest.mark.parametrize(
    ("content", "extra", "needles"),
    [
        ("[c]\nsize = [640, 480]\n", [], ["is missing matrix, distortions, rotation, translation"]),
        ("not toml at all [", [], ["not valid TOML"]),
        (None, ["--extri", "x.yml"], ["only used with EasyMocap input"]),
        (None, ["--width", "640"], ["give both --width and --height"]),
        (None, ["--fps", "-3"], ["--fps must be a positive number"]),
        (None, ["--format", "qca"], ["not valid XML"]),
    ],
)
def test_convert_refuses_bad_input_with_one_line_and_writes_nothing(rng, tmp_path, capsys, content, extra, needles):
    src = tmp_path / "calib.toml"
    src.write_text(rig_to_toml(make_rig(rng)) if content is None else content)
    out = tmp_path / "calibration.json"
    assert main(["calib", "convert", str(src), "--out", str(out), *extra]) == 2
    one_error_line(capsys, *needles)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["calib.toml"]  # no temporary file left either


def test_convert_keeps_an_existing_output_when_refusing(tmp_path, capsys):
    (tmp_path / "calib.toml").write_text("[c]\n")
    out = tmp_path / "calibration.json"
    out.write_text("old\n")
    assert main(["calib", "convert", str(tmp_path / "calib.toml"), "--out", str(out)]) == 2
    one_error_line(capsys, "[c] is missing size")
    assert out.read_text() == "old\n"


def test_convert_refuses_missing_unknown_and_self_overwrite(rng, tmp_path, capsys):
    assert main(["calib", "convert", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "c.json")]) == 2
    one_error_line(capsys, "nope.toml: no such file")
    (tmp_path / "notes.txt").write_text("hello\n")
    assert main(["calib", "convert", str(tmp_path / "notes.txt"), "--out", str(tmp_path / "c.json")]) == 2
    one_error_line(capsys, "cannot tell the calibration format")
    (tmp_path / "calib.toml").write_text(rig_to_toml(make_rig(rng)))
    assert main(["calib", "convert", str(tmp_path / "calib.toml"), "--out", str(tmp_path / "calib.toml")]) == 2
    one_error_line(capsys, "would overwrite the input")


def test_convert_help_names_the_formats(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["calib", "convert", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for needle in ("Pose2Sim / Anipose", "EasyMocap intri.yml", "Qualisys .qca.txt", "--extri", "--fps", "--width"):
        assert needle in out
    with pytest.raises(SystemExit) as exc:
        main(["calib", "convert", "x.toml", "--out", "y.json", "--format", "json"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# -- intrinsics ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def board_images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("board")
    images, _ = render_views(np.random.default_rng(11), n=6)
    paths = []
    for i, img in enumerate(images):
        paths.append(folder / f"view{i}.png")
        cv2.imwrite(str(paths[-1]), img)
    blank = folder / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    return [str(p) for p in paths], str(blank)


def test_intrinsics_writes_the_calibration(board_images, tmp_path, capsys):
    views, blank = board_images
    out = tmp_path / "cam0_intrinsics.json"
    args = ["calib", "intrinsics", *views, blank, "--board", "9x6", "--square", "0.025", "--out", str(out)]
    assert main(args) == 0
    doc = json.loads(out.read_text())
    assert (doc["width"], doc["height"]) == (640, 480)
    assert doc["images_used"] == views and doc["images_rejected"] == [blank]
    assert doc["board"] == {"cols": 9, "rows": 6, "square_m": 0.025}
    assert doc["options"] == {"detector": "classic", "fix_aspect_ratio": False, "fix_k3": False}
    np.testing.assert_allclose(np.diag(doc["K"])[:2], np.diag(K_TRUE)[:2], rtol=0.01)
    assert doc["rms_px"] < 0.3 and len(doc["dist"]) == 5 and set(doc["per_view_rms_px"]) == set(views)
    printed = capsys.readouterr().out
    assert "board in 6 of 7 images" in printed and "rejected (no board found)" in printed
    assert main([*args, "--fix-aspect-ratio", "--detector", "sb"]) == 0
    doc = json.loads(out.read_text())
    assert doc["K"][0][0] == doc["K"][1][1] and doc["options"]["detector"] == "sb"


@pytest.mark.parametrize(
    ("board", "square", "needles"),
    [
        ("9by6", "0.025", ["board must be COLSxROWS of inner corners (e.g. 9x6), got '9by6'"]),
        ("1x6", "0.025", ["at least 2x2 inner corners"]),
        ("9x6", "0", ["--square must be a positive length in metres"]),
        ("7x5", "0.025", ["no 7x5 chessboard found in any of the 2 images", "inner corners"]),
    ],
)
def test_intrinsics_refuses_bad_options_with_one_line(board_images, tmp_path, capsys, board, square, needles):
    views, _ = board_images
    out = tmp_path / "k.json"
    assert main(["calib", "intrinsics", *views[:2], "--board", board, "--square", square, "--out", str(out)]) == 2
    one_error_line(capsys, *needles)
    assert not out.exists()


def test_intrinsics_refuses_unreadable_missing_and_mixed_images(board_images, tmp_path, capsys):
    views, _ = board_images
    out = tmp_path / "k.json"
    common = ["--board", "9x6", "--square", "0.025", "--out", str(out)]
    (tmp_path / "broken.jpg").write_bytes(b"this is not a jpeg")
    assert main(["calib", "intrinsics", *views, str(tmp_path / "broken.jpg"), *common]) == 2
    one_error_line(capsys, "broken.jpg: cannot read the image")
    assert main(["calib", "intrinsics", *views, str(tmp_path / "gone.png"), *common]) == 2
    one_error_line(capsys, "gone.png: no such image file")
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((240, 320), np.uint8))
    assert main(["calib", "intrinsics", *views, str(tmp_path / "small.png"), *common]) == 2
    one_error_line(capsys, "small.png is 320x240", "one camera at a time")
    assert main(["calib", "intrinsics", *views[:2], *common]) == 2
    one_error_line(capsys, "found in only 2 of 2 images; at least 3 are needed")
    assert not out.exists()


def test_intrinsics_cli_matches_the_opencv_reference(shared_data, tmp_path):
    folder = shared_data / "calibration" / "opencv_stereo_chessboard"
    out = tmp_path / "left.json"
    images = [str(p) for p in sorted(folder.glob("left*.jpg"))]
    assert main(["calib", "intrinsics", *images, "--board", "9x6", "--square", "0.025", "--out", str(out)]) == 0
    K = np.array(json.loads(out.read_text())["K"])
    fs = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)  # keep it open for getNode
    ref = fs.getNode("camera_matrix").mat()
    np.testing.assert_allclose(np.diag(K)[:2], np.diag(ref)[:2], rtol=0.01)
    np.testing.assert_allclose(K[:2, 2], ref[:2, 2], atol=3.0)
