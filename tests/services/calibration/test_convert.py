import json
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.calibration.convert import (
    convert,
    detect_format,
    fit_to_video,
    read_qca,
    read_toml,
    rig_from_easymocap,
    rig_from_qca,
    rig_from_toml,
    rig_to_easymocap,
    rig_to_toml,
    write_easymocap,
    write_toml,
)
from services.calibration.intrinsics import board_points, find_chessboard
from services.geometry.camera import Camera, Rig
from services.io.trc import pose2sim_yup_to_zup, read_trc

DEMO = "multiview/pose2sim_demo_singleperson"
QCA = f"{DEMO}/calibration/Calib.qca.txt"
P2S_TOML = f"{DEMO}/calibration/Calib_qualisys_opencv_from_github_a948c20.toml"
TRC = f"{DEMO}/reference_pose3d_markerless/S00_P00_T01_BalancingTrial_0-100.trc"
BOXES = Path(__file__).resolve().parents[2] / "data" / "pose2sim_person_boxes.json"
UPPER_BODY = ("Head", "Neck", "RShoulder", "LShoulder", "RElbow", "LElbow", "RWrist", "LWrist", "RHip", "LHip")


def make_rig(rng, fps=None):
    cams = []
    for i, dist in enumerate(([], [-0.21, 0.07, 0.001, -0.002], [-0.3, 0.1, 0.0005, 0.0007, -0.02])):
        az = 2 * np.pi * i / 3 + rng.uniform(-0.2, 0.2)
        eye = [4.0 * np.cos(az), 4.0 * np.sin(az), rng.uniform(1.5, 2.8)]
        cam = Camera.look_at(
            f"cam{i + 1}",
            eye,
            rng.uniform(-0.3, 0.3, 3) + np.array([0.0, 0.0, 1.0]),
            640 + 32 * i,
            480,
            rng.uniform(500, 900),
            rng.uniform(500, 900),
            dist=np.array(dist),
        )
        K = cam.K.copy()
        K[0, 2] += rng.uniform(-20, 20)
        K[1, 2] += rng.uniform(-20, 20)
        cams.append(Camera(cam.name, cam.width, cam.height, K, cam.dist, cam.R, cam.t))
    return Rig(tuple(cams), fps=fps)


def assert_rigs_equal(a, b, tol=1e-9):
    assert a.names == b.names
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        assert ca.size == cb.size
        assert ca.dist.shape == cb.dist.shape
        for f in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(ca, f), getattr(cb, f), rtol=0, atol=tol, err_msg=f"{ca.name} {f}")


# -- TOML ------------------------------------------------------------------------------------------
def test_toml_round_trip(rng, tmp_path):
    rig = make_rig(rng, fps=30.0)
    path = tmp_path / "calib.toml"
    write_toml(rig, path)
    back = read_toml(path, fps=30.0)
    assert_rigs_equal(rig, back)
    assert back.fps == 30.0
    assert read_toml(path).fps is None
    doc = tomllib.loads(path.read_text())
    assert doc["cam1"]["distortions"] == [0.0, 0.0, 0.0, 0.0]  # Pose2Sim wants four at least
    assert doc["cam3"]["size"] == [704, 480] and doc["metadata"]["adjusted"] is False


def test_toml_quotes_names_that_are_not_bare_keys(rng):
    rig = make_rig(rng)
    cams = [Camera("left cam", *rig.cameras[0].size, rig.cameras[0].K, [], rig.cameras[0].R, rig.cameras[0].t)]
    text = rig_to_toml(Rig(tuple(cams)))
    assert '["left cam"]' in text
    assert rig_from_toml(text).names == ["left cam"]


def test_toml_anipose_layout():
    text = """
[cam_0]
name = "A"
size = [1280, 720]
matrix = [[1000.0, 0.0, 640.0], [0.0, 1001.0, 360.0], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.01, 0.0, 0.0, 0.002]
rotation = [0.0, 0.0, 0.0]
translation = [0.1, 0.2, 3.0]
fisheye = false

[cam_1]
size = [1280.0, 720.0]
matrix = [[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [0.0, 1.5707963267948966, 0.0]
translation = [0.0, 0.0, 4.0]

[metadata]
adjusted = true
error = 0.3
"""
    rig = rig_from_toml(text, fps=25)
    assert rig.names == ["A", "cam_1"] and rig.fps == 25.0
    a, b = rig.cameras
    assert a.size == (1280, 720) and a.dist.tolist() == [-0.1, 0.01, 0.0, 0.0, 0.002]
    np.testing.assert_allclose(a.R, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(b.R @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], atol=1e-12)  # 90 degrees about y
    assert b.dist.size == 0


TOML_CAM = """[c]
size = [640, 480]
matrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [0.1, 0.2, 0.3]
translation = [0.0, 0.0, 3.0]
"""


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace("translation = [0.0, 0.0, 3.0]\n", ""), r"\[c\] is missing translation"),
        (lambda s: s.replace("size = [640, 480]", "size = [640]"), r"size must have shape \(2,\)"),
        (lambda s: s.replace("size = [640, 480]", "size = [640.5, 480]"), "two positive whole numbers"),
        (lambda s: s.replace("[0.0, 0.0, 1.0]]", "[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]"), r"matrix must have shape"),
        (lambda s: s.replace("rotation = [0.1, 0.2, 0.3]", "rotation = [0.1, 0.2]"), "Rodrigues vector"),
        (
            lambda s: s.replace("rotation = [0.1, 0.2, 0.3]", "rotation = [[1.0, 0, 0], [0, 1.0, 0], [0, 0.5, 1.0]]"),
            "R is not a rotation matrix",
        ),
        (lambda s: s.replace("distortions = [0.0, 0.0, 0.0, 0.0]", "distortions = [0.1, 0.2, 0.3]"), "dist must"),
        (lambda s: s.replace("distortions = [0.0, 0.0, 0.0, 0.0]", 'distortions = ["a"]'), "list of numbers"),
        (lambda s: s + "fisheye = true\n", "fisheye cameras are not supported"),
        (lambda s: "version = 2\n" + s, "unexpected top-level key 'version'"),
        (lambda s: s.replace("[c]", "[c"), "not valid TOML"),
        (lambda s: "[metadata]\nerror = 0.0\n", "no cameras found"),
    ],
)
def test_toml_refuses_malformed_input_naming_the_problem(edit, message):
    rig_from_toml(TOML_CAM)  # the unedited one is fine
    with pytest.raises(ValueError, match=message):
        rig_from_toml(edit(TOML_CAM), source="x.toml")


# -- EasyMocap -------------------------------------------------------------------------------------
def test_easymocap_round_trip(rng, tmp_path):
    rig = make_rig(rng)
    write_easymocap(rig, tmp_path / "intri.yml", tmp_path / "extri.yml")
    back = convert(tmp_path / "intri.yml", fps=50)  # extri.yml found beside intri.yml
    assert back.fps == 50.0
    assert_rigs_equal(rig, back, tol=1e-9)
    text = (tmp_path / "intri.yml").read_text()
    assert "W_cam2: 672" in text and "H_cam2: 480" in text
    fs = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_READ)
    rvec, Rot = fs.getNode("R_cam3").mat(), fs.getNode("Rot_cam3").mat()
    assert rvec.shape == (3, 1) and Rot.shape == (3, 3)
    np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], rig.cameras[2].R, atol=1e-12)


EASY_INTRI = """%YAML:1.0
---
names:
  - "1"
  - 2
K_1: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1000.0, 0.0, 960.0, 0.0, 1000.0, 540.0, 0.0, 0.0, 1.0]
dist_1: !!opencv-matrix
  rows: 1
  cols: 5
  dt: d
  data: [-0.1, 0.01, 0.0, 0.0, 0.0]
K_2: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1100.0, 0.0, 950.0, 0.0, 1100.0, 530.0, 0.0, 0.0, 1.0]
dist_2: !!opencv-matrix
  rows: 5
  cols: 1
  dt: d
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
"""

EASY_EXTRI = """%YAML:1.0
---
names:
  - "1"
  - "2"
R_1: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.0, 0.0, 0.0]
T_1: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.0, 0.0, 3.0]
R_2: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.0, 0.3, 0.0]
Rot_2: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [0.955336489125606, 0.0, 0.29552020666134, 0.0, 1.0, 0.0, -0.29552020666134, 0.0, 0.955336489125606]
T_2: !!opencv-matrix
  rows: 3
  cols: 1
  dt: d
  data: [0.5, 0.0, 3.0]
"""


def test_easymocap_without_size_needs_width_and_height():
    with pytest.raises(
        ValueError, match=r"camera '1' has no image size \(W_1, H_1\); give it with --width and --height"
    ):
        rig_from_easymocap(EASY_INTRI, EASY_EXTRI)
    rig = rig_from_easymocap(EASY_INTRI, EASY_EXTRI, width=1920, height=1080)
    assert rig.names == ["1", "2"]
    assert rig.cameras[0].size == (1920, 1080) and rig.cameras[0].dist.tolist() == [-0.1, 0.01, 0.0, 0.0, 0.0]
    assert rig.cameras[1].dist.size == 0
    np.testing.assert_allclose(rig.cameras[1].R, cv2.Rodrigues(np.array([0.0, 0.3, 0.0]))[0], atol=1e-12)
    np.testing.assert_allclose(rig.cameras[0].center, [0.0, 0.0, -3.0])
    with pytest.raises(ValueError, match="both width and height"):
        rig_from_easymocap(EASY_INTRI, EASY_EXTRI, width=1920)


def test_easymocap_size_in_file_must_agree_with_given_size():
    intri = EASY_INTRI + "W_1: 1280\nH_1: 720\nW_2: 1280\nH_2: 720\n"
    assert rig_from_easymocap(intri, EASY_EXTRI).cameras[1].size == (1280, 720)
    with pytest.raises(ValueError, match="is 1280x720 in the file, but 1920x1080 was given"):
        rig_from_easymocap(intri, EASY_EXTRI, width=1920, height=1080)


@pytest.mark.parametrize(
    ("intri", "extri", "message"),
    [
        (EASY_INTRI.replace("K_2:", "Kx_2:"), EASY_EXTRI, "camera '2' has no K_2 matrix"),
        (EASY_INTRI.replace("dist_1:", "distx_1:"), EASY_EXTRI, r"no dist_1 \(or D_1\)"),
        (EASY_INTRI, EASY_EXTRI.replace("T_2:", "Tx_2:"), "camera '2' has no T_2 translation"),
        (EASY_INTRI, EASY_EXTRI.replace("R_1:", "Rx_1:"), r"no R_1 \(Rodrigues\) or Rot_1"),
        (EASY_INTRI, EASY_EXTRI.replace("data: [0.0, 0.3, 0.0]", "data: [0.0, 0.4, 0.0]"), "R_2 and Rot_2 disagree"),
        (EASY_INTRI, EASY_EXTRI.replace('  - "2"\n', ""), "camera '2' of intri.yml is not in its names list"),
        (EASY_INTRI.replace("names:", "cams:"), EASY_EXTRI, "missing or empty 'names'"),
        (
            EASY_INTRI.replace("  rows: 1\n  cols: 5", "  rows: 1\n  cols: 3").replace(
                "data: [-0.1, 0.01, 0.0, 0.0, 0.0]", "data: [-0.1, 0.01, 0.0]"
            ),
            EASY_EXTRI,
            "dist must have 0, 4, 5",
        ),
        (EASY_EXTRI, EASY_EXTRI, "this is an extri.yml"),
        ("%YAML:1.0\n---\nnames: [a\n  b: : :\n", EASY_EXTRI, "not an OpenCV FileStorage YAML file"),
    ],
)
def test_easymocap_refuses_malformed_input_naming_the_problem(intri, extri, message):
    with pytest.raises(ValueError, match=message):
        rig_from_easymocap(intri, extri, width=1920, height=1080)


def test_easymocap_writer_refuses_names_that_cannot_be_keys(rng):
    cam = make_rig(rng).cameras[0]
    with pytest.raises(ValueError, match="letters, digits, _ and -"):
        rig_to_easymocap(Rig((Camera("cam 1", 640, 480, cam.K, [], cam.R, cam.t),)))


# -- Qualisys --------------------------------------------------------------------------------------
def qca_text(cameras, extra_camera=""):
    """A .qca.txt holding ``cameras`` (list of (Camera, left, top, attrs)), written with the documented conventions."""
    out = ['<?xml version="1.0"?>\n<calibration type="regular"><cameras>']
    for cam, left, top, attrs in cameras:
        M = (np.diag([1.0, -1.0, -1.0]) @ cam.R).tolist()
        c = (cam.center * 1000).tolist()
        K = cam.K.tolist()
        r = " ".join(f'r{i + 1}{j + 1}="{M[i][j]!r}"' for i in range(3) for j in range(3))
        d = cam.dist.tolist() + [0.0] * (5 - cam.dist.size)
        out.append(
            f'<camera active="1" model="Miqus Video" serial="{cam.name}" viewrotation="0" {attrs}>'
            f'<fov_video left="{left}" top="{top}" right="{left + cam.width - 1}" bottom="{top + cam.height - 1}"/>'
            f'<transform {r} x="{c[0]!r}" y="{c[1]!r}" z="{c[2]!r}"/>'
            f'<intrinsic focalLengthU="{K[0][0] * 64!r}" focalLengthV="{K[1][1] * 64!r}" '
            f'centerPointU="{(K[0][2] + left) * 64!r}" centerPointV="{(K[1][2] + top) * 64!r}" '
            f'radialDistortion1="{d[0]!r}" radialDistortion2="{d[1]!r}" radialDistortion3="{d[4]!r}" '
            f'tangentalDistortion1="{d[2]!r}" tangentalDistortion2="{d[3]!r}" skew="0"/></camera>'
        )
    out.append(extra_camera + "</cameras></calibration>")
    return "".join(out)


def test_qca_synthetic_round_trip_with_fov_offsets_and_natural_order(rng):
    rig = make_rig(rng)
    cams = [(rig.cameras[2], 16, 8, ""), (rig.cameras[0], 0, 0, ""), (rig.cameras[1], 100, 40, "")]
    marker_cam = '<camera model="Miqus M3" serial="ir1"><fov_video left="0" top="0" right="9" bottom="9"/></camera>'
    back = rig_from_qca(qca_text(cams, marker_cam), fps=100)
    assert back.fps == 100.0
    assert_rigs_equal(rig, _drop_zero_k3(back), tol=1e-9)


def _drop_zero_k3(rig):
    cams = [
        Camera(c.name, c.width, c.height, c.K, c.dist[:4] if c.dist.size == 5 and c.dist[4] == 0 else c.dist, c.R, c.t)
        for c in rig.cameras
    ]
    return Rig(tuple(cams), rig.fps)


def test_qca_video_resolution_scales_intrinsics_like_pose2sim(rng):
    cam = make_rig(rng).cameras[0]
    cam = Camera(cam.name, 1920, 1080, cam.K, cam.dist, cam.R, cam.t)
    rig = rig_from_qca(qca_text([(cam, 0, 0, 'video_resolution="720p"')]))
    out = rig.cameras[0]
    assert out.size == (1280, 720)
    np.testing.assert_allclose(out.K[:2], cam.K[:2] * 2 / 3, atol=1e-9)
    np.testing.assert_allclose(out.R, cam.R, atol=1e-12)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace('viewrotation="0"', 'viewrotation="90"'), "viewrotation=90 is not supported"),
        (lambda s: s.replace(' focalLengthV="', ' focalLengthW="'), "<intrinsic> has no focalLengthV attribute"),
        (lambda s: s.replace(' r22="', ' r22="x'), "r22="),
        (lambda s: re.sub(r'r11="[^"]*"', 'r11="0.5"', s), "R is not a rotation matrix"),
        (lambda s: s.replace('skew="0"', 'skew="0.1"'), "skew"),
        (
            lambda s: s.replace('model="Miqus Video"', 'model="Oqus 7+"'),
            r"no video cameras \(camera models: Oqus 7\+\)",
        ),
        (
            lambda s: s.replace("<calibration", "<calib").replace("</calibration>", "</calib>"),
            "root element is <calib>",
        ),
        (lambda s: s[:-20], "not valid XML"),
        (lambda s: s.replace('video_resolution="1080p"', 'video_resolution="big"'), "video_resolution='big'"),
    ],
)
def test_qca_refuses_malformed_input_naming_the_problem(rng, edit, message):
    text = qca_text([(make_rig(rng).cameras[1], 0, 0, 'video_resolution="1080p"')])
    rig_from_qca(text)
    with pytest.raises(ValueError, match=message):
        rig_from_qca(edit(text), source="x.qca.txt")


def test_qca_agrees_with_pose2sim_toml(shared_data):
    """Everything but the distortion scaling agrees with Pose2Sim's own conversion to ~1e-15."""
    ours = read_qca(shared_data / QCA)
    theirs = read_toml(shared_data / P2S_TOML)
    compat = read_qca(shared_data / QCA, pose2sim_distortion=True)
    assert ours.names == ["cam01", "cam02", "cam03", "cam04"]
    assert theirs.names == ["cam_01", "cam_02", "cam_03", "cam_04"]  # Pose2Sim renames them
    for a, b, c in zip(ours.cameras, theirs.cameras, compat.cameras, strict=True):
        assert a.size == b.size == (1088, 1920)
        np.testing.assert_allclose(a.K, b.K, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.R, b.R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-12)
        np.testing.assert_allclose(c.dist, b.dist, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a.dist[:4], 64 * b.dist, rtol=1e-12, atol=0)  # Pose2Sim divides by 64
        assert a.dist[4] == 0.0


def test_qca_convention_centre_in_mm_and_axes(shared_data):
    """transform x, y, z is the optical centre (mm); r1j, r2j, r3j are the camera's x, y-up, z-back axes."""
    rig = read_qca(shared_data / QCA)
    root = ET.parse(shared_data / QCA).getroot()
    for cam, elem in zip(rig.cameras, root.findall("cameras/camera"), strict=True):
        tr = elem.find("transform").attrib
        np.testing.assert_allclose(cam.center, [float(tr[k]) / 1000 for k in "xyz"], atol=1e-12)
        np.testing.assert_allclose(-cam.R[1], [float(tr[f"r2{j}"]) for j in (1, 2, 3)], atol=1e-15)
        np.testing.assert_allclose(-cam.optical_axis, [float(tr[f"r3{j}"]) for j in (1, 2, 3)], atol=1e-15)
        # upright portrait views: image "up" (-y of OpenCV) is close to world +z, the lens looks down a little
        assert -cam.R[1] @ [0, 0, 1] > 0.8 and -0.7 < cam.optical_axis[2] < 0
        # every camera looks at the middle of the capture volume
        to_origin = -cam.center[:2] / np.linalg.norm(cam.center[:2])
        assert cam.optical_axis[:2] @ to_origin / np.linalg.norm(cam.optical_axis[:2]) > 0.7


def test_qca_distortion_is_right_as_written_not_divided_by_64(shared_data):
    """The file's distortion fits the real checkerboard photos of each camera; Pose2Sim's (/64) does not."""
    ours = read_qca(shared_data / QCA)
    theirs = read_toml(shared_data / P2S_TOML)
    obj = board_points((4, 7), 0.06).astype(np.float32)
    fixed = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
    fixed |= cv2.CALIB_FIX_TANGENT_DIST
    ratios = []
    for i, (a, b) in enumerate(zip(ours.cameras, theirs.cameras, strict=True)):
        folder = shared_data / DEMO / "calibration" / "intrinsics" / f"int_cam0{i + 1}_img"
        corners = [
            find_chessboard(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (4, 7)) for f in sorted(folder.glob("*.jpg"))
        ]
        pts = [c.astype(np.float32) for c in corners if c is not None]
        assert len(pts) >= 6
        objs = [obj] * len(pts)
        _, _, free, _, _ = cv2.calibrateCamera(objs, pts, a.size, None, None, flags=cv2.CALIB_FIX_K3)
        k1 = free.ravel()[0]
        assert abs(k1 - a.dist[0]) < abs(k1 - b.dist[0]), (a.name, k1, a.dist[0], b.dist[0])
        rms = {}
        for which, cam in (("file", a), ("pose2sim", b)):
            d = np.zeros(5)
            d[: cam.dist.size] = cam.dist
            rms[which], *_ = cv2.calibrateCamera(objs, pts, a.size, np.array(cam.K), d, flags=fixed)
        assert rms["file"] < rms["pose2sim"], (a.name, rms)
        ratios.append(rms["file"] / rms["pose2sim"])
    assert np.mean(ratios) < 0.85


# -- dispatch --------------------------------------------------------------------------------------
def test_detect_format_by_name_and_content(rng, tmp_path):
    rig = make_rig(rng)
    (tmp_path / "a.toml").write_text(rig_to_toml(rig))
    (tmp_path / "a.cal").write_text(rig_to_toml(rig))
    intri, extri = rig_to_easymocap(rig)
    (tmp_path / "intri.yml").write_text(intri)
    (tmp_path / "intri.txt").write_text(intri)
    (tmp_path / "extri.yml").write_text(extri)
    (tmp_path / "c.qca.txt").write_text(qca_text([(rig.cameras[0], 0, 0, "")]))
    (tmp_path / "c.xml").write_text(qca_text([(rig.cameras[0], 0, 0, "")]))
    (tmp_path / "notes.txt").write_text("hello = 1\n")
    expected = {
        "a.toml": "toml",
        "a.cal": "toml",
        "intri.yml": "easymocap",
        "intri.txt": "easymocap",
        "c.qca.txt": "qca",
        "c.xml": "qca",
    }
    for name, kind in expected.items():
        assert detect_format(tmp_path / name) == kind, name
    with pytest.raises(ValueError, match=r"cannot tell the calibration format.*Pose2Sim/Anipose \.toml"):
        detect_format(tmp_path / "notes.txt")
    with pytest.raises(FileNotFoundError, match="no such file"):
        detect_format(tmp_path / "missing.toml")
    assert_rigs_equal(convert(tmp_path / "a.cal"), rig)
    assert_rigs_equal(convert(tmp_path / "intri.txt", extri_path=tmp_path / "extri.yml"), rig)
    assert convert(tmp_path / "c.xml", fmt="qca").names == ["cam1"]


def test_convert_refuses_options_that_do_not_apply(rng, tmp_path):
    rig = make_rig(rng)
    write_toml(rig, tmp_path / "a.toml")
    with pytest.raises(ValueError, match="only used with EasyMocap input, this is toml"):
        convert(tmp_path / "a.toml", extri_path=tmp_path / "extri.yml")
    with pytest.raises(ValueError, match="toml files carry the image size"):
        convert(tmp_path / "a.toml", width=640, height=480)
    with pytest.raises(ValueError, match="fps must be a positive number"):
        convert(tmp_path / "a.toml", fps=0)
    with pytest.raises(ValueError, match="unknown calibration format 'json'"):
        convert(tmp_path / "a.toml", fmt="json")
    with pytest.raises(ValueError, match="not valid XML"):
        convert(tmp_path / "a.toml", fmt="qca")
    write_easymocap(rig, tmp_path / "e" / "intri.yml", tmp_path / "e" / "other.yml")
    with pytest.raises(ValueError, match=r"need the extri\.yml too; give it with --extri"):
        convert(tmp_path / "e" / "intri.yml")


# -- videos that are not the calibrated size -------------------------------------------------------
def test_fit_to_video_maps_pixels_like_a_letterbox(rng):
    cam = make_rig(rng).cameras[2]  # 704x480, with distortion
    X = rng.uniform([-1, -1, 0.5], [1, 1, 1.5], (50, 3))
    uv = cam.project(X)
    boxed = fit_to_video(cam, 640, 480)  # 704x480 -> 640x436, 22 rows of padding above
    assert boxed.size == (640, 480) and fit_to_video(cam, *cam.size) is cam
    expected = (uv + 0.5) * [640 / 704, 436 / 480] - 0.5 + [0, 22]
    np.testing.assert_allclose(boxed.project(X), expected, atol=1e-9)
    with pytest.raises(ValueError, match="width must be a positive whole number"):
        fit_to_video(cam, 0, 480)


def test_fit_to_video_matches_the_demo_videos(shared_data):
    """cam01's balancing video (1080 wide) is its 1088-wide static trial scaled and letterboxed."""
    cam = read_qca(shared_data / QCA)["cam01"]
    frames = {}
    for folder in ("videos", "static_trial_videos"):
        cap = cv2.VideoCapture(str(shared_data / DEMO / folder / "cam01.mp4"))
        ok, frame = cap.read()
        cap.release()
        assert ok
        frames[folder] = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    small, full = frames["videos"], frames["static_trial_videos"]
    assert small.shape == (1920, 1080) and full.shape == (1920, 1088)
    cv2.setRNGSeed(0)
    sift = cv2.SIFT_create(3000)
    k1, d1 = sift.detectAndCompute(full, None)
    k2, d2 = sift.detectAndCompute(small, None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.7 * n.distance]
    src = np.array([k1[m.queryIdx].pt for m in good])
    dst = np.array([k2[m.trainIdx].pt for m in good])
    A, inliers = cv2.estimateAffine2D(src, dst, ransacReprojThreshold=1.0, maxIters=5000)
    assert inliers.sum() > 100
    grid = np.stack(np.meshgrid(np.linspace(50, 1038, 5), np.linspace(50, 1870, 7)), -1).reshape(-1, 2)
    measured = grid @ A[:, :2].T + A[:, 2]
    boxed = fit_to_video(cam, 1080, 1920)
    predicted = boxed.normalized_to_pixels(np.linalg.solve(cam.K, np.c_[grid, np.ones(len(grid))].T).T[:, :2])
    assert np.abs(predicted - measured).max() < 1.0
    cropped = grid - [4, 0]  # a centred crop of 8 columns instead would be off by pixels
    assert np.abs(cropped - measured).max() > 5.0


# -- the real check: Pose2Sim's 3D markers projected onto the real videos --------------------------
def _video_size(path):
    cap = cv2.VideoCapture(str(path))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    return size


WRONG_AXES = {
    "y-up file read as z-up": lambda p: p,
    "x, -z, y (the usual y-up to z-up turn)": lambda p: np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1),
    "x, z, y (swapping y and z)": lambda p: p[..., [0, 2, 1]],
}

# The markerless "Head" keypoint (top of the head) lies up to 23 px beyond the cap in the tilted pose
# of frame 50 (cam03), as the overlay shows; 40 px is about 8 cm at the cameras' 4 m. The wrong
# conventions miss by hundreds of pixels.
BOX_MARGIN_PX = 40.0


def _inside(uv, box, margin):
    return (
        (uv[:, 0] >= box[0] - margin)
        & (uv[:, 0] <= box[2] + margin)
        & (uv[:, 1] >= box[1] - margin)
        & (uv[:, 1] <= box[3] + margin)
    )


@pytest.mark.parametrize("calibration", ["qca", "toml"])
def test_trc_markers_project_onto_the_person_in_every_camera(shared_data, calibration):
    rig = read_qca(shared_data / QCA) if calibration == "qca" else read_toml(shared_data / P2S_TOML)
    trc = read_trc(shared_data / TRC)  # y-up, as Pose2Sim writes it
    boxes = json.loads(BOXES.read_text())
    idx = [trc.markers.index(n) for n in UPPER_BODY]
    assert trc.points.shape == (100, 21, 3)
    inside_wrong = {name: [] for name in WRONG_AXES}
    for frame, per_cam in boxes["frames"].items():
        yup = trc.points[int(frame), idx]  # TRC row i is video frame i
        for cam, (name, box) in zip(rig.cameras, sorted(per_cam.items()), strict=True):
            video = shared_data / DEMO / "videos" / f"{name}.mp4"
            size = _video_size(video)
            assert list(size) == boxes["video_sizes"][name]
            assert cam.size == (1088, 1920)
            vcam = fit_to_video(cam, *size)
            world = pose2sim_yup_to_zup(yup)
            assert np.all(vcam.depth(world) > 2.0)
            uv = vcam.project(world)
            ok = _inside(uv, box, BOX_MARGIN_PX)
            assert ok.all(), (frame, name, [UPPER_BODY[i] for i in np.flatnonzero(~ok)], uv[~ok].round(1).tolist())
            # the head is above the hips in the image
            assert uv[0, 1] < uv[8:, 1].min()
            for wrong, fn in WRONG_AXES.items():
                inside_wrong[wrong].extend(_inside(vcam.project(fn(yup)), box, BOX_MARGIN_PX))
    for wrong, flags in inside_wrong.items():
        assert np.mean(flags) < 0.5, (wrong, np.mean(flags))
