import cv2
import numpy as np
import pytest

from services.geometry.camera import (
    Camera,
    OrthographicCamera,
    Rig,
    epipolar_lines,
    fundamental_matrix,
    orthographic_approximation,
    triangulate,
)
from services.geometry.rigs import default_rig
from services.io.calibration import read_calibration, write_calibration
from services.io.files import FormatError, read_json, write_json

DISTS = {
    "none": [],
    "k1k2p1p2": [-0.2, 0.05, 0.001, -0.0015],
    "k3": [-0.25, 0.08, 0.001, -0.001, -0.01],
    "rational": [-0.2, 0.05, 0.001, -0.001, 0.01, 0.02, 0.005, 0.001],
    "thin_prism": [-0.2, 0.05, 0.001, -0.001, 0.01, 0.02, 0.005, 0.001, 0.001, -0.0005, 0.0007, 0.0002],
}


def make_camera(dist=(), name="c"):
    return Camera.look_at(name, [3.0, -2.0, 2.4], [0.0, 0.0, 1.0], 640, 480, 560.0, 565.0, dist=np.array(dist))


def scene_points(rng, n=200):
    return rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], size=(n, 3))


@pytest.mark.parametrize("dist", list(DISTS.values()), ids=list(DISTS))
def test_projection_agrees_with_opencv(dist, rng):
    cam = make_camera(dist)
    X = scene_points(rng)
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, np.asarray(dist, dtype=np.float64))
    np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-6, rtol=0)


def test_projection_with_depth_is_project_and_depth(rng):
    cam = make_camera(DISTS["k3"])
    X = np.concatenate([scene_points(rng), [[6.0, -4.0, 4.0]]])  # the last one behind the camera
    uv, depth = cam.project_with_depth(X)
    np.testing.assert_array_equal(uv, cam.project(X))
    np.testing.assert_array_equal(depth, cam.depth(X))
    assert depth[-1] < 0 < depth[:-1].min()


@pytest.mark.parametrize("dist", [DISTS["k3"], DISTS["rational"], DISTS["thin_prism"]], ids=["k3", "rational", "prism"])
def test_undistortion_agrees_with_opencv_and_round_trips(dist):
    cam = make_camera(dist)
    X = scene_points(np.random.default_rng(7))
    uv = cam.project(X)
    xy = cam.pixels_to_normalized(uv)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, R=None, P=None, criteria=criteria).reshape(-1, 2)
    np.testing.assert_allclose(xy, ref, atol=1e-7)
    Xc = cam.to_camera(X)
    np.testing.assert_allclose(xy, Xc[:, :2] / Xc[:, 2:], atol=1e-9)


def test_backprojected_rays_pass_through_the_points(rng):
    cam = make_camera(DISTS["k3"])
    X = scene_points(rng)
    origins, dirs = cam.backproject(cam.project(X))
    np.testing.assert_allclose(origins, np.repeat(cam.center[None], len(X), 0))
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    to_point = X - origins
    perp = to_point - (to_point * dirs).sum(1, keepdims=True) * dirs
    assert np.abs(perp).max() < 1e-8
    assert ((to_point * dirs).sum(1) > 0).all()


def test_points_at_depths_project_to_the_pixel():
    cam = make_camera(DISTS["k1k2p1p2"])
    pts = cam.points_at_depths([100.0, 300.0], [1.0, 2.5, 7.0])
    np.testing.assert_allclose(cam.project(pts), [[100.0, 300.0]] * 3, atol=1e-7)
    np.testing.assert_allclose(cam.depth(pts), [1.0, 2.5, 7.0], atol=1e-9)


def test_epipolar_lines_hold_the_matching_points(rng):
    rig = default_rig()
    a, b = rig.cameras[0], rig.cameras[1]
    X = rng.uniform([-1, -1, 0.5], [1, 1, 1.8], size=(50, 3))
    lines = epipolar_lines(a, b, a.project(X))
    ub = b.undistort_pixels(b.project(X))
    d = np.abs((lines[:, :2] * ub).sum(1) + lines[:, 2])
    assert d.max() < 1e-6
    # independent reference: OpenCV's 8-point estimate from exact correspondences
    F = fundamental_matrix(a, b)
    ref_F, _ = cv2.findFundamentalMat(a.undistort_pixels(a.project(X)), ub, cv2.FM_8POINT)
    ref_F /= np.linalg.norm(ref_F)
    assert min(np.abs(F - ref_F).max(), np.abs(F + ref_F).max()) < 1e-4


def test_triangulation_agrees_with_opencv():
    rig = default_rig()
    X = np.array([0.3, -0.2, 1.4])
    pix = np.array([c.project(X)[0] for c in rig.cameras])
    np.testing.assert_allclose(triangulate(rig.cameras, pix), X, atol=1e-8)
    a, b = rig.cameras[0], rig.cameras[2]
    Pa = np.hstack([a.R, a.t[:, None]])
    Pb = np.hstack([b.R, b.t[:, None]])
    h = cv2.triangulatePoints(Pa, Pb, a.pixels_to_normalized(pix[0]).T, b.pixels_to_normalized(pix[2]).T)
    np.testing.assert_allclose(h[:3, 0] / h[3, 0], triangulate([a, b], pix[[0, 2]]), atol=1e-8)
    with pytest.raises(ValueError, match="at least two cameras"):
        triangulate([a], pix[:1])


def test_rescaled_camera_matches_resized_image(rng):
    cam = make_camera(DISTS["k3"])
    half = cam.rescaled(0.5)
    assert (half.width, half.height) == (320, 240)
    X = scene_points(rng)
    np.testing.assert_allclose(half.project(X), (cam.project(X) + 0.5) * 0.5 - 0.5, atol=1e-9)
    # a bright 2x2 block in a resized image lands where the rescaled camera says
    img = np.zeros((480, 640), np.float32)
    img[200:202, 300:302] = 1.0
    small = cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA)
    r, c = np.unravel_index(np.argmax(small), small.shape)
    centre = (np.array([300.5, 200.5]) + 0.5) * 0.5 - 0.5
    assert (c, r) == tuple(np.round(centre).astype(int))
    with pytest.raises(ValueError, match="scale must be a positive"):
        cam.rescaled(0.0)


def test_look_at_puts_the_target_at_the_principal_point():
    cam = Camera.look_at("c", [2, 2, 2], [0, 0, 1], 640, 480, 500.0)
    np.testing.assert_allclose(cam.project([0, 0, 1]), [[319.5, 239.5]], atol=1e-9)
    assert cam.project([0, 0, 1.5])[0, 1] < 239.5  # world up is image up
    np.testing.assert_allclose(cam.center, [2, 2, 2], atol=1e-12)


def test_orthographic_approximation_is_close_near_the_point(rng):
    cam = make_camera()
    p = np.array([0.1, 0.2, 1.1])
    ortho = orthographic_approximation(cam, p, 200, 300)
    X = p + rng.normal(scale=0.05, size=(30, 3))
    persp = cam.project(X) - cam.project(p)
    orth = ortho.project(X) - ortho.project(p)
    assert np.abs(persp - orth).max() < 0.05 * np.abs(persp).max() + 0.5
    np.testing.assert_allclose(ortho.project(p), [[99.5, 149.5]], atol=1e-9)
    with pytest.raises(ValueError, match="in front of the camera"):
        orthographic_approximation(cam, cam.center - cam.optical_axis, 10, 10)


def test_orthographic_from_angles_looks_at_the_origin_from_above():
    v = OrthographicCamera.from_angles(0.0, np.deg2rad(30), 100.0, 64, 96, 31.5, 47.5)
    np.testing.assert_allclose(v.project([0, 0, 0]), [[31.5, 47.5]])
    assert v.project([0, 0, 1])[0, 1] < 47.5  # up is up
    # the viewer sits at +x: a point nearer the viewer has a smaller depth
    np.testing.assert_allclose(v.depth([1, 0, 0])[0], -np.cos(np.deg2rad(30)), atol=1e-12)
    # seen from +x, world +y is on the image's right
    assert v.project([0, 1, 0])[0, 0] > 31.5
    with pytest.raises(ValueError, match="pixels per metre"):
        OrthographicCamera(np.eye(3), -1.0, 10, 10, 0, 0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"R": np.diag([1.0, 1.0, 1.02])}, "not a rotation"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "reflection"),
        ({"K": np.array([[-500.0, 0, 320], [0, 500, 240], [0, 0, 1]])}, "positive focal"),
        ({"K": np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 2]])}, "last row"),
        ({"dist": np.zeros(3)}, "0, 4, 5, 8 or 12"),
        ({"width": 0}, "positive integer"),
        ({"t": np.array([0.0, np.nan, 1.0])}, "finite"),
        ({"name": "a/b"}, "without slashes"),
    ],
)
def test_invalid_cameras_are_refused(change, message):
    good = {
        "name": "c",
        "width": 640,
        "height": 480,
        "K": np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
        "dist": np.zeros(5),
        "R": np.eye(3),
        "t": np.zeros(3),
    }
    good.update(change)
    with pytest.raises(ValueError, match=message):
        Camera(**good)


def test_rig_round_trips_through_calibration_json(tmp_path):
    rig = default_rig()
    write_calibration(rig, tmp_path / "calibration.json")
    back = read_calibration(tmp_path / "calibration.json")
    assert back.names == rig.names and back.fps == 20.0
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        for f in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    with pytest.raises(KeyError, match="cameras are cam0, cam1, cam2"):
        back["nope"]


def test_bad_calibration_files_name_the_problem(tmp_path):
    p = tmp_path / "calibration.json"
    p.write_text("{not json")
    with pytest.raises(FormatError, match="invalid JSON at line 1"):
        read_calibration(p)
    doc = default_rig().to_dict()
    del doc["fps"]
    write_json(p, doc)
    with pytest.raises(FormatError, match='"fps" is missing'):
        read_calibration(p)
    assert read_calibration(p, require_fps=False).fps is None
    doc = default_rig().to_dict()
    doc["cameras"][1]["name"] = "cam0"
    write_json(p, doc)
    with pytest.raises(FormatError, match="unique, repeated: cam0"):
        read_calibration(p)
    doc = default_rig().to_dict()
    del doc["cameras"][2]["K"]
    write_json(p, doc)
    with pytest.raises(FormatError, match="'cam2' is missing K"):
        read_calibration(p)
    doc = default_rig().to_dict()
    doc["cameras"][0]["R"] = [[1, 0], [0, 1]]
    write_json(p, doc)
    with pytest.raises(FormatError, match=r"R must have shape \(3, 3\)"):
        read_calibration(p)
    assert read_json(p)["cameras"][0]["R"] == [[1, 0], [0, 1]]
    with pytest.raises(FormatError, match="no such file"):
        read_calibration(tmp_path / "absent.json")


def test_default_rig_matches_its_description():
    rig = default_rig()
    assert len(rig) == 3
    for cam in rig.cameras:
        assert (cam.width, cam.height) == (640, 480)
        assert abs(cam.center[2] - 2.5) < 1e-9
        for corner in ([2, 2, 0], [-2, 2, 0], [2, -2, 1.8], [0, 0, 0]):
            assert cam.depth(corner)[0] > 0
        assert cam.in_image(cam.project([0, 0, 1.0]))[0]
    az = sorted(np.degrees(np.arctan2(c.center[1], c.center[0])) for c in rig.cameras)
    gaps = np.diff(az)
    assert np.all((gaps >= 90) & (gaps <= 120))
    with pytest.raises(ValueError, match="at least one camera"):
        Rig(cameras=())
