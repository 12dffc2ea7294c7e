import json
import tarfile
import zipfile

import cv2
import numpy as np
import pytest

from services.body.model import JOINT_NAMES
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from services.io.files import FormatError, atomic_write_bytes, read_json, write_json
from services.io.sequence import GroundTruth, load_sequence, open_sequence, write_groundtruth, write_image


def small_rig():
    return default_rig()


def make_sequence(root, n=4, ext="png", gt=True, masks=True, background=1):
    rig = small_rig()
    write_calibration(rig, root / "calibration.json")
    rng = np.random.default_rng(3)
    for cam in rig.cameras:
        for i in range(n):
            img = rng.integers(0, 255, size=(cam.height, cam.width, 3), dtype=np.uint8)
            img[0, 0] = (i, 10, 20)
            write_image(root / "frames" / cam.name / f"{i:06d}.{ext}", img)
            if masks:
                m = np.zeros((cam.height, cam.width), np.uint8)
                m[100:200, 300:350] = 255
                write_image(root / "masks" / cam.name / f"{i:06d}.png", m)
        for b in range(background):
            write_image(root / "background" / cam.name / f"bg{b}.png", np.zeros((cam.height, cam.width, 3), np.uint8))
    if gt:
        positions = {i: {0: np.arange(24, dtype=float).reshape(8, 3) + i} for i in range(n)}
        write_groundtruth(GroundTruth(positions), root / "groundtruth.json")
    return rig


def test_a_frames_sequence_loads_with_everything(tmp_path):
    make_sequence(tmp_path)
    seq = load_sequence(tmp_path)
    assert seq.cameras == ["cam0", "cam1", "cam2"]
    assert seq.indices == [0, 1, 2, 3] and seq.source == "frames" and seq.rig.fps == 20.0
    img = seq.read_frame("cam1", 2)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8 and tuple(img[0, 0]) == (2, 10, 20)
    assert seq.has_masks and seq.read_mask("cam0", 0).sum() == 100 * 50
    assert len(seq.background_frames("cam2")) == 1
    np.testing.assert_array_equal(seq.groundtruth.people(3)[0], np.arange(24).reshape(8, 3) + 3)
    assert seq.groundtruth.people(99) == {}
    with pytest.raises(ValueError, match="frame index 7 is not in this sequence"):
        seq.read_frame("cam0", 7)
    with pytest.raises(KeyError, match="no camera named"):
        seq.read_frame("nope", 0)


def test_groundtruth_round_trips_and_uses_the_documented_layout(tmp_path):
    make_sequence(tmp_path, n=2)
    doc = read_json(tmp_path / "groundtruth.json")
    assert doc["joints"] == list(JOINT_NAMES)
    assert doc["frames"][1] == {
        "index": 1,
        "people": [{"id": 0, "positions": (np.arange(24).reshape(8, 3) + 1.0).tolist()}],
    }
    assert GroundTruth.from_dict(doc).to_dict() == doc


@pytest.mark.parametrize("fmt", ["zip", "tar.gz"])
def test_archives_open_like_directories_and_are_cleaned_up(tmp_path, fmt):
    src = tmp_path / "seq"
    src.mkdir()
    make_sequence(src, n=2, ext="jpg", masks=False, background=0)
    archive = tmp_path / f"seq.{fmt}"
    if fmt == "zip":
        with zipfile.ZipFile(archive, "w") as zf:
            for p in src.rglob("*"):
                zf.write(p, "myseq/" + str(p.relative_to(src)))
    else:
        with tarfile.open(archive, "w:gz") as tf:
            tf.add(src, arcname=".")
    with open_sequence(archive) as seq:
        root = seq.root
        assert seq.indices == [0, 1] and not seq.has_masks
        assert seq.read_frame("cam0", 1).shape == (480, 640, 3)
    assert not root.exists()


def test_archive_members_may_not_escape(tmp_path):
    archive = tmp_path / "evil.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("../outside.txt", "x")
        zf.writestr("calibration.json", "{}")
    with pytest.raises(FormatError, match="outside the archive"), open_sequence(archive):
        pass
    assert not (tmp_path.parent / "outside.txt").exists()
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="not a valid zip"), open_sequence(bad):
        pass
    other = tmp_path / "seq.rar"
    other.write_bytes(b"x")
    with pytest.raises(FormatError, match=r"directory or a \.zip"), open_sequence(other):
        pass


def test_video_sequences(tmp_path):
    rig = small_rig()
    write_calibration(rig, tmp_path / "calibration.json")
    (tmp_path / "videos").mkdir()
    for cam in rig.cameras:
        vw = cv2.VideoWriter(
            str(tmp_path / "videos" / f"{cam.name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 20, (cam.width, cam.height)
        )
        assert vw.isOpened()
        for i in range(5):
            vw.write(np.full((cam.height, cam.width, 3), 40 * i, np.uint8))
        vw.release()
    seq = load_sequence(tmp_path)
    assert seq.source == "videos" and seq.indices == [0, 1, 2, 3, 4]
    assert abs(int(seq.read_frame("cam0", 3).mean()) - 120) <= 2
    assert abs(int(seq.read_frame("cam0", 1).mean()) - 40) <= 2  # going back re-opens the video
    assert abs(int(seq.read_frame("cam0", 4).mean()) - 160) <= 2
    seq.close()


def test_inconsistent_sequences_are_refused_with_a_reason(tmp_path):
    make_sequence(tmp_path, n=3, masks=False, background=0, gt=False)
    (tmp_path / "frames" / "cam2" / "000001.png").unlink()
    with pytest.raises(FormatError, match=r"camera 'cam2' has different frame indices than 'cam0' \(missing \[1\]"):
        load_sequence(tmp_path)
    write_image(tmp_path / "frames" / "cam2" / "000001.png", np.zeros((240, 320, 3), np.uint8))
    write_image(tmp_path / "frames" / "cam2" / "000000.png", np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(FormatError, match=r"image is 320x240 but calibration\.json says camera 'cam2' is 640x480"):
        load_sequence(tmp_path)


def test_missing_parts_are_named(tmp_path):
    with pytest.raises(FormatError, match="no such sequence directory"):
        load_sequence(tmp_path / "absent")
    with pytest.raises(FormatError, match=r"no calibration\.json"):
        load_sequence(tmp_path)
    write_calibration(small_rig(), tmp_path / "calibration.json")
    with pytest.raises(FormatError, match="neither frames/ nor videos/"):
        load_sequence(tmp_path)
    (tmp_path / "frames" / "cam0").mkdir(parents=True)
    with pytest.raises(FormatError, match="cam0: no frames named"):
        load_sequence(tmp_path)
    write_image(tmp_path / "frames" / "cam0" / "000000.png", np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(FormatError, match="frames/cam1/ is missing"):
        load_sequence(tmp_path)


@pytest.mark.parametrize(
    ("doc", "msg"),
    [
        ({"joints": ["torso"], "frames": []}, "joints must be"),
        ({"joints": list(JOINT_NAMES), "frames": [{"index": "0", "people": []}]}, 'integer "index"'),
        (
            {"joints": list(JOINT_NAMES), "frames": [{"index": 0, "people": [{"id": 0, "positions": [[0, 0, 0]]}]}]},
            "8 finite",
        ),
        (
            {"joints": list(JOINT_NAMES), "frames": [{"index": 0, "people": []}, {"index": 0, "people": []}]},
            "appears twice",
        ),
    ],
)
def test_bad_groundtruth_is_refused(doc, msg):
    with pytest.raises(FormatError, match=msg):
        GroundTruth.from_dict(doc)


def test_groundtruth_frames_must_exist(tmp_path):
    make_sequence(tmp_path, n=2, masks=False, background=0)
    doc = read_json(tmp_path / "groundtruth.json")
    doc["frames"].append({"index": 50, "people": []})
    write_json(tmp_path / "groundtruth.json", doc)
    with pytest.raises(FormatError, match=r"frame indices \[50\] are not frames"):
        load_sequence(tmp_path)


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "a.json"
    write_json(p, {"v": 1})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("os.replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(p, b'{"v": 2}')
    assert json.loads(p.read_text()) == {"v": 1}
    assert [x.name for x in tmp_path.iterdir()] == ["a.json"]
