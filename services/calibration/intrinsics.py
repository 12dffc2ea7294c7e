"""Intrinsic calibration of one camera from chessboard images (OpenCV).

The images are arrays passed in; reading them from files is the caller's job (the CLI does it,
one image at a time, so that only the corners are kept in memory).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DETECTORS = ("classic", "sb")
MIN_VIEWS = 3

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
_SUBPIX_MAX_HALF_WINDOW = 11


@dataclass(frozen=True)
class IntrinsicCalibration:
    """The result of :func:`calibrate_intrinsics`.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    K : (3, 3) float array
        Intrinsic matrix in pixels.
    dist : (5,) float array
        OpenCV distortion ``k1 k2 p1 p2 k3``.
    rms_px : float
        RMS reprojection error over all corners of the used images, pixels.
    per_view_rms_px : tuple of float
        RMS reprojection error of each used image, pixels, in the order of ``used``.
    used, rejected : tuple of str
        Labels of the images in which the board was found / not found.
    board : (int, int)
        Inner corners ``(columns, rows)``.
    square : float
        Side of a square in metres.
    detector : str
        ``"classic"`` or ``"sb"`` (see :func:`find_chessboard`).
    fix_aspect_ratio, fix_k3 : bool
        Whether ``fx = fy`` and ``k3 = 0`` were imposed.
    """

    width: int
    height: int
    K: FloatArray
    dist: FloatArray
    rms_px: float
    per_view_rms_px: tuple[float, ...]
    used: tuple[str, ...]
    rejected: tuple[str, ...]
    board: tuple[int, int]
    square: float
    detector: str
    fix_aspect_ratio: bool
    fix_k3: bool

    def to_dict(self) -> dict[str, Any]:
        """The result as a JSON document (what ``posetrellis calib intrinsics`` writes)."""
        return {
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "rms_px": self.rms_px,
            "per_view_rms_px": dict(zip(self.used, self.per_view_rms_px, strict=True)),
            "images_used": list(self.used),
            "images_rejected": list(self.rejected),
            "board": {"cols": self.board[0], "rows": self.board[1], "square_m": self.square},
            "options": {"detector": self.detector, "fix_aspect_ratio": self.fix_aspect_ratio, "fix_k3": self.fix_k3},
        }


def _check_board(board: tuple[int, int], square: float | None = None) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in board)
    except (TypeError, ValueError):
        raise ValueError(f"board must be (columns, rows) of inner corners, got {board!r}") from None
    if cols < 2 or rows < 2 or (cols, rows) != tuple(board):
        raise ValueError(f"board must have at least 2x2 inner corners as whole numbers, got {board!r}")
    if square is not None and (not np.isfinite(square) or square <= 0):
        raise ValueError(f"square must be a positive length in metres, got {square!r}")
    return cols, rows


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners as columns x rows.

    Raises
    ------
    ValueError
        If ``text`` is not two whole numbers >= 2 joined by ``x``.
    """
    parts = text.lower().replace("×", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"board must be COLSxROWS of inner corners (e.g. 9x6), got {text!r}")
    return _check_board((int(parts[0]), int(parts[1])))


def board_points(board: tuple[int, int], square: float) -> FloatArray:
    """(cols * rows, 3) float array, metres: the inner corners on the board plane ``z = 0``, row by row."""
    cols, rows = _check_board(board, square)
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square
    return np.hstack([grid, np.zeros((grid.shape[0], 1))])


def _grey(image: NDArray[Any], what: str) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"{what}: expected an 8-bit image, got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2 or min(img.shape) < 8:
        raise ValueError(f"{what}: expected an (H, W) or (H, W, 3) image, got shape {np.asarray(image).shape}")
    return np.ascontiguousarray(img)


def find_chessboard(image: NDArray[Any], board: tuple[int, int], detector: str = "classic") -> FloatArray | None:
    """Find the inner corners of a chessboard.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 array
        Grey or BGR image.
    board : (int, int)
        Inner corners ``(columns, rows)``.
    detector : {"classic", "sb"}
        ``"classic"``: ``cv2.findChessboardCorners`` (adaptive threshold, normalised image) refined
        by ``cv2.cornerSubPix``, as OpenCV's calibration sample does; the half window is 11 px
        (the sample's) or less, never more than 0.4 of the smallest corner spacing, so that it
        does not reach the neighbouring corners. ``"sb"``: ``cv2.findChessboardCornersSB``
        (exhaustive, accuracy mode), which refines itself.

    Returns
    -------
    (cols * rows, 2) float array or None
        Corner pixels ``(u, v)``, in the order of :func:`board_points` up to the board's symmetry;
        ``None`` when the board is not found.
    """
    cols, rows = _check_board(board)
    if detector not in DETECTORS:
        raise ValueError(f"detector must be one of {', '.join(DETECTORS)}, got {detector!r}")
    grey = _grey(image, "image")
    if detector == "sb":
        found, corners = cv2.findChessboardCornersSB(
            grey, (cols, rows), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        )
        if not found or corners is None:
            return None
        return np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    found, corners = cv2.findChessboardCorners(
        grey, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found or corners is None:
        return None
    pts = np.asarray(corners, dtype=np.float32).reshape(-1, 2)
    grid = pts.reshape(rows, cols, 2)
    spacing = min(
        float(np.linalg.norm(np.diff(grid, axis=1), axis=2).min()),
        float(np.linalg.norm(np.diff(grid, axis=0), axis=2).min()),
    )
    half = int(max(2, min(_SUBPIX_MAX_HALF_WINDOW, 0.4 * spacing)))
    refined = cv2.cornerSubPix(grey, pts.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), _SUBPIX_CRITERIA)
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)


def calibrate_from_corners(
    corners: Sequence[FloatArray],
    image_size: tuple[int, int],
    board: tuple[int, int],
    square: float,
    *,
    fix_aspect_ratio: bool = False,
    fix_k3: bool = False,
) -> tuple[float, FloatArray, FloatArray, tuple[float, ...]]:
    """Run ``cv2.calibrateCamera`` on detected corners.

    Parameters
    ----------
    corners : sequence of (cols * rows, 2) float arrays
        Corner pixels per view (:func:`find_chessboard`); at least :data:`MIN_VIEWS`.
    image_size : (int, int)
        ``(width, height)`` in pixels.
    board, square
        Inner corners ``(columns, rows)``; square side in metres.
    fix_aspect_ratio : bool
        Impose ``fx = fy`` (``CALIB_FIX_ASPECT_RATIO`` with an initial ratio of 1).
    fix_k3 : bool
        Impose ``k3 = 0`` (``CALIB_FIX_K3``), steadier with few or central views.

    Returns
    -------
    rms_px : float
    K : (3, 3) float array
    dist : (5,) float array
    per_view_rms_px : tuple of float
    """
    obj = board_points(board, square)
    n = obj.shape[0]
    if len(corners) < MIN_VIEWS:
        raise ValueError(f"calibration needs the board in at least {MIN_VIEWS} images, got {len(corners)}")
    img_pts = []
    for i, c in enumerate(corners):
        arr = np.asarray(c, dtype=np.float64)
        if arr.shape != (n, 2):
            raise ValueError(
                f"corners[{i}] must have shape ({n}, 2) for a {board[0]}x{board[1]} board, got {arr.shape}"
            )
        img_pts.append(arr.astype(np.float32))
    width, height = (int(v) for v in image_size)
    flags = 0
    if fix_aspect_ratio:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    obj_pts = [obj.astype(np.float32)] * len(img_pts)
    rms, K, dist, _, _, _, _, per_view = cv2.calibrateCameraExtended(
        obj_pts, img_pts, (width, height), np.eye(3), np.zeros(5), flags=flags
    )
    return (
        float(rms),
        np.asarray(K, dtype=np.float64),
        np.asarray(dist, dtype=np.float64).ravel()[:5],
        tuple(float(v) for v in np.asarray(per_view).ravel()),
    )


def calibrate_intrinsics(
    images: Sequence[NDArray[Any]],
    board: tuple[int, int],
    square: float,
    *,
    names: Sequence[str] | None = None,
    detector: str = "classic",
    fix_aspect_ratio: bool = False,
    fix_k3: bool = False,
) -> IntrinsicCalibration:
    """Calibrate K and the distortion of one camera from chessboard images.

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) uint8 arrays
        All of the same size.
    board : (int, int)
        Inner corners ``(columns, rows)``, e.g. ``(9, 6)``.
    square : float
        Side of a square in metres (sets the scale of the board poses only; K does not depend on it).
    names : sequence of str or None
        Labels of the images for ``used`` / ``rejected`` (default ``"0"``, ``"1"``, ...).
    detector : {"classic", "sb"}
        See :func:`find_chessboard`.
    fix_aspect_ratio, fix_k3 : bool
        See :func:`calibrate_from_corners`.

    Returns
    -------
    IntrinsicCalibration

    Raises
    ------
    ValueError
        If images differ in size, are not 8-bit, or the board is found in fewer than
        :data:`MIN_VIEWS` of them (the message says in how many).
    """
    cols, rows = _check_board(board, square)
    labels = [str(i) for i in range(len(images))] if names is None else [str(n) for n in names]
    if len(labels) != len(images):
        raise ValueError(f"got {len(labels)} names for {len(images)} images")
    if not images:
        raise ValueError("no images given")
    size: tuple[int, int] | None = None
    found: list[FloatArray] = []
    used: list[str] = []
    rejected: list[str] = []
    for label, image in zip(labels, images, strict=True):
        shape = np.asarray(image).shape
        if len(shape) < 2:
            raise ValueError(f"image {label}: expected an (H, W) or (H, W, 3) image, got shape {shape}")
        this = (int(shape[1]), int(shape[0]))
        if size is None:
            size = this
        elif this != size:
            raise ValueError(f"image {label} is {this[0]}x{this[1]}, the first image is {size[0]}x{size[1]}")
        corners = find_chessboard(image, (cols, rows), detector)
        if corners is None:
            rejected.append(label)
        else:
            found.append(corners)
            used.append(label)
    if size is None:
        raise ValueError("no images given")
    return calibration_result(
        found,
        used,
        rejected,
        size,
        (cols, rows),
        square,
        detector=detector,
        fix_aspect_ratio=fix_aspect_ratio,
        fix_k3=fix_k3,
    )


def calibration_result(
    corners: Sequence[FloatArray],
    used: Sequence[str],
    rejected: Sequence[str],
    image_size: tuple[int, int],
    board: tuple[int, int],
    square: float,
    *,
    detector: str,
    fix_aspect_ratio: bool,
    fix_k3: bool,
) -> IntrinsicCalibration:
    """Calibrate from corners already found and package the result (used by the CLI, which reads
    and searches the images one at a time).

    Raises
    ------
    ValueError
        If the board was found in no image, or in fewer than :data:`MIN_VIEWS`.
    """
    cols, rows = _check_board(board, square)
    total = len(used) + len(rejected)
    if not used:
        raise ValueError(
            f"no {cols}x{rows} chessboard found in any of the {total} images (check --board: inner corners)"
        )
    if len(used) < MIN_VIEWS:
        raise ValueError(
            f"the {cols}x{rows} chessboard was found in only {len(used)} of {total} images; "
            f"at least {MIN_VIEWS} are needed"
        )
    rms, K, dist, per_view = calibrate_from_corners(
        corners, image_size, (cols, rows), square, fix_aspect_ratio=fix_aspect_ratio, fix_k3=fix_k3
    )
    K.setflags(write=False)
    dist.setflags(write=False)
    return IntrinsicCalibration(
        width=int(image_size[0]),
        height=int(image_size[1]),
        K=K,
        dist=dist,
        rms_px=rms,
        per_view_rms_px=per_view,
        used=tuple(used),
        rejected=tuple(rejected),
        board=(cols, rows),
        square=float(square),
        detector=detector,
        fix_aspect_ratio=fix_aspect_ratio,
        fix_k3=fix_k3,
    )
