import cv2
import numpy as np
import pytest

from services.calibration.intrinsics import (
    board_points,
    calibrate_from_corners,
    calibrate_intrinsics,
    calibration_result,
    find_chessboard,
    parse_board,
)

CHESS = "calibration/opencv_stereo_chessboard"
K_TRUE = np.array([[610.0, 0.0, 327.0], [0.0, 605.0, 236.0], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.22, 0.06, 0.0, 0.0, 0.0])
SIZE = (640, 480)


def board_texture(board, px=24, border=24):
    cols, rows = board
    h, w = (rows + 1) * px + 2 * border, (cols + 1) * px + 2 * border
    img = np.full((h, w), 235, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y, x = border + r * px, border + c * px
                img[y : y + px, x : x + px] = 20
    return img, px, border


def render_views(rng, board=(9, 6), square=0.025, n=10, K=K_TRUE, dist=DIST_TRUE, size=SIZE, noise=2.0):
    """Chessboard images seen by a camera (K, dist) from random poses; the board fills part of the view.

    Rendered at twice the size and averaged down, with pixel centres kept consistent. Returns the
    images and the true corner pixels.
    """
    tex, px, border = board_texture(board)
    S = np.array(
        [
            [square / px, 0, -(border + px - 0.5) * square / px],
            [0, square / px, -(border + px - 0.5) * square / px],
            [0, 0, 1],
        ]
    )
    K2 = K.copy()
    K2[:2] *= 2
    K2[0, 2] += 0.5
    K2[1, 2] += 0.5
    w2, h2 = size[0] * 2, size[1] * 2
    grid = np.stack(np.meshgrid(np.arange(w2), np.arange(h2)), -1).reshape(-1, 1, 2).astype(np.float64)
    undist = cv2.undistortPoints(grid, K2, dist, P=K2).reshape(-1, 2)
    obj = board_points(board, square)
    images, truths = [], []
    while len(images) < n:
        rvec = rng.uniform(-0.6, 0.6, 3)
        rvec[2] = rng.uniform(-0.3, 0.3)
        R = cv2.Rodrigues(rvec)[0]
        centre = obj.mean(axis=0)
        t = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.45, 0.7)]) - R @ centre
        truth = cv2.projectPoints(obj, rvec, t, K, dist)[0].reshape(-1, 2)
        if truth.min() < 30 or truth[:, 0].max() > size[0] - 30 or truth[:, 1].max() > size[1] - 30:
            continue
        H = K2 @ np.c_[R[:, :2], t] @ S
        src = cv2.perspectiveTransform(undist.reshape(-1, 1, 2), np.linalg.inv(H)).reshape(h2, w2, 2)
        big = cv2.remap(
            tex, src[..., 0].astype(np.float32), src[..., 1].astype(np.float32), cv2.INTER_LINEAR, borderValue=160
        )
        img = cv2.resize(big, size, interpolation=cv2.INTER_AREA).astype(np.float64)
        img += rng.normal(0, noise, img.shape)
        images.append(np.clip(img, 0, 255).astype(np.uint8))
        truths.append(truth)
    return images, truths


@pytest.fixture(scope="module")
def views():
    return render_views(np.random.default_rng(7))


@pytest.mark.parametrize("detector", ["classic", "sb"])
def test_corners_match_the_rendered_truth(views, detector):
    images, truths = views
    for img, truth in zip(images[:4], truths[:4], strict=True):
        found = find_chessboard(img, (9, 6), detector)
        assert found is not None and found.shape == (54, 2)
        if np.linalg.norm(found[0] - truth[0]) > np.linalg.norm(found[0] - truth[-1]):
            found = found[::-1]  # the board's 180-degree symmetry
        assert np.abs(found - truth).max() < 0.3


@pytest.mark.parametrize("detector", ["classic", "sb"])
def test_recovers_the_rendering_camera(views, detector):
    images, _ = views
    blank = np.full((480, 640, 3), 128, np.uint8)
    cal = calibrate_intrinsics([*images, blank], (9, 6), 0.025, detector=detector)
    assert cal.rejected == ("10",) and len(cal.used) == 10
    assert (cal.width, cal.height) == SIZE
    np.testing.assert_allclose(np.diag(cal.K)[:2], np.diag(K_TRUE)[:2], rtol=0.005)
    np.testing.assert_allclose(cal.K[:2, 2], K_TRUE[:2, 2], atol=2.0)
    assert abs(cal.dist[0] - DIST_TRUE[0]) < 0.03
    assert cal.rms_px < 0.2 and len(cal.per_view_rms_px) == 10
    doc = cal.to_dict()
    assert doc["images_rejected"] == ["10"] and doc["board"] == {"cols": 9, "rows": 6, "square_m": 0.025}
    assert set(doc) >= {"width", "height", "K", "dist", "rms_px", "images_used", "per_view_rms_px", "options"}


def test_fix_aspect_ratio_and_fix_k3(views):
    images, _ = views
    cal = calibrate_intrinsics(images, (9, 6), 0.025, fix_aspect_ratio=True, fix_k3=True)
    assert cal.K[0, 0] == cal.K[1, 1] and cal.dist[4] == 0.0
    assert cal.fix_aspect_ratio and cal.fix_k3
    assert abs(cal.K[0, 0] / np.sqrt(610 * 605) - 1) < 0.02
    free = calibrate_intrinsics(images, (9, 6), 0.025)
    assert free.rms_px < cal.rms_px  # the rendering camera has fx / fy = 1.008


def test_refusals_name_the_problem(views):
    images, _ = views
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(ValueError, match="no 9x6 chessboard found in any of the 2 images"):
        calibrate_intrinsics([blank, blank], (9, 6), 0.025)
    with pytest.raises(ValueError, match="found in only 2 of 3 images; at least 3 are needed"):
        calibrate_intrinsics([images[0], images[1], blank], (9, 6), 0.025)
    with pytest.raises(ValueError, match="image b is 320x240, the first image is 640x480"):
        calibrate_intrinsics([images[0], images[0][:240, :320]], (9, 6), 0.025, names=["a", "b"])
    with pytest.raises(ValueError, match="expected an 8-bit image"):
        calibrate_intrinsics([images[0].astype(np.float32)], (9, 6), 0.025)
    with pytest.raises(ValueError, match="square must be a positive length"):
        calibrate_intrinsics(images, (9, 6), -1.0)
    with pytest.raises(ValueError, match="got 1 names for 2 images"):
        calibrate_intrinsics(images[:2], (9, 6), 0.025, names=["a"])
    with pytest.raises(ValueError, match="detector must be one of classic, sb"):
        find_chessboard(images[0], (9, 6), "magic")
    with pytest.raises(ValueError, match=r"corners\[0\] must have shape \(54, 2\)"):
        calibrate_from_corners([np.zeros((10, 2))] * 3, SIZE, (9, 6), 0.025)
    with pytest.raises(ValueError, match="no 9x6 chessboard found in any of the 1 images"):
        calibration_result(
            [], [], ["x.png"], SIZE, (9, 6), 0.025, detector="classic", fix_aspect_ratio=False, fix_k3=False
        )


@pytest.mark.parametrize(("text", "board"), [("9x6", (9, 6)), ("4X7", (4, 7)), (" 10 x 7 ", (10, 7))])
def test_parse_board(text, board):
    assert parse_board(text) == board


@pytest.mark.parametrize("text", ["9", "9x", "x6", "9x6x2", "9.5x6", "1x6", "-9x6", "nine by six"])
def test_parse_board_refuses(text):
    with pytest.raises(ValueError, match=r"COLSxROWS|at least 2x2"):
        parse_board(text)


def test_board_points():
    pts = board_points((3, 2), 0.05)
    assert pts.shape == (6, 3)
    np.testing.assert_allclose(pts[[0, 1, 3, 5]], [[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.1, 0.05, 0]])


def test_agrees_with_opencv_reference_calibration(shared_data):
    """OpenCV's sample calibration of left*.jpg (left_intrinsics.yml, CALIB_FIX_ASPECT_RATIO)."""
    folder = shared_data / CHESS
    ref = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K_ref = ref.getNode("camera_matrix").mat()
    assert ref.getNode("flags").real() == cv2.CALIB_FIX_ASPECT_RATIO
    files = sorted(folder.glob("left*.jpg"))
    assert len(files) == int(ref.getNode("nframes").real()) == 13
    images = [cv2.imread(str(f)) for f in files]
    for fix in (False, True):
        cal = calibrate_intrinsics(images, (9, 6), 0.025, names=[f.name for f in files], fix_aspect_ratio=fix)
        assert len(cal.used) == 13 and cal.rejected == ()
        assert (cal.width, cal.height) == (640, 480)
        np.testing.assert_allclose(np.diag(cal.K)[:2], np.diag(K_ref)[:2], rtol=0.01)
        np.testing.assert_allclose(cal.K[:2, 2], K_ref[:2, 2], atol=3.0)
        # every view fits to a fraction of a pixel (the reference has 1.18 px for left02.jpg,
        # whose 22-px corner spacing is smaller than its 23-px sub-pixel window)
        assert max(cal.per_view_rms_px) < 0.3 and cal.rms_px < ref.getNode("avg_reprojection_error").real()
