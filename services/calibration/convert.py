"""Import calibrations made by other tools into a :class:`~services.geometry.camera.Rig`.

Formats
-------
``toml``
    Pose2Sim / Anipose (aniposelib ``CameraGroup.dump``): one table per camera with ``name``,
    ``size = [width, height]`` (pixels), ``matrix`` (3x3, pixels), ``distortions`` (OpenCV order),
    ``rotation`` (Rodrigues vector, world to camera), ``translation`` (metres, world to camera) and
    ``fisheye``; a ``[metadata]`` table is skipped. :func:`rig_to_toml` writes the same layout.
``easymocap``
    OpenCV FileStorage YAML as EasyMocap writes it: ``intri.yml`` (``names``, ``K_<name>``,
    ``dist_<name>``, optional ``H_<name>`` / ``W_<name>`` image size) and ``extri.yml``
    (``R_<name>`` Rodrigues vector or ``Rot_<name>`` 3x3 matrix, ``T_<name>`` metres, world to camera).
    EasyMocap files often lack the image size; it must then be given (``width``, ``height``).
``qca``
    Qualisys ``.qca.txt`` XML; see :func:`rig_from_qca` for the conventions, worked out against
    Pose2Sim's conversion and the real images of its demo.

None of these formats carries the frame rate: pass ``fps`` (the rig keeps ``None`` otherwise, which
``read_calibration(require_fps=False)`` accepts and a sequence's ``calibration.json`` does not).
The world frame is the source's own; Pose2Sim, Anipose and Qualisys calibrations of the usual
kind have z up and metres (Qualisys in mm, converted here), as posetrellis expects.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.geometry.camera import Camera, Rig
from services.io.files import FormatError, atomic_write_bytes

FloatArray = NDArray[np.float64]

FORMATS = ("toml", "easymocap", "qca")

_FLIP_YZ = np.diag([1.0, -1.0, -1.0])
_QCA_SUBPIXELS = 64.0
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


# -- helpers -------------------------------------------------------------------------------------
def _read_text(path: str | os.PathLike[str]) -> str:
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise IsADirectoryError(f"{p}: is a directory, expected a calibration file") from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"{p}: not UTF-8 text ({exc.reason})") from None


def _array(value: Any, shape: tuple[int, ...], what: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def _size(value: Any, what: str) -> tuple[int, int]:
    arr = _array(value, (2,), what)
    if np.any(arr != np.round(arr)) or np.any(arr <= 0):
        raise ValueError(f"{what} must be two positive whole numbers [width, height], got {arr.tolist()}")
    return int(arr[0]), int(arr[1])


def _rodrigues_to_matrix(rvec: FloatArray) -> FloatArray:
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return np.asarray(R, dtype=np.float64)


def _matrix_to_rodrigues(R: FloatArray) -> FloatArray:
    rvec, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    return np.asarray(rvec, dtype=np.float64).ravel()


def _camera(source: str, name: str, **fields: Any) -> Camera:
    try:
        return Camera(name=name, **fields)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _rig(source: str, cameras: list[Camera], fps: float | None) -> Rig:
    if not cameras:
        raise ValueError(f"{source}: no cameras found")
    try:
        return Rig(cameras=tuple(cameras), fps=None if fps is None else float(fps))
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _natural_key(name: str) -> list[Any]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


# -- Pose2Sim / Anipose TOML ------------------------------------------------------------------------
def rig_from_toml(text: str, *, fps: float | None = None, source: str = "TOML") -> Rig:
    """Parse a Pose2Sim / Anipose calibration TOML.

    Parameters
    ----------
    text : str
        The TOML document: one table per camera, plus an optional ``[metadata]`` table (ignored).
    fps : float or None
        Frame rate to store in the rig (the format has none).
    source : str
        Name used in error messages (the file name).

    Returns
    -------
    Rig
        Cameras in file order; ``name`` defaults to the table name.

    Raises
    ------
    ValueError
        On invalid TOML, a missing field, a wrong shape, fisheye cameras (not supported by the
        OpenCV pinhole model used here) or an invalid camera, naming the table and the field.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"{source}: not valid TOML ({exc})") from None
    cameras = []
    for key, table in doc.items():
        if key == "metadata":
            continue
        if not isinstance(table, dict):
            raise FormatError(
                f"{source}: unexpected top-level key {key!r}; expected one table per camera and an optional [metadata]"
            )
        where = f"{source}: [{key}]"
        missing = [f for f in ("size", "matrix", "distortions", "rotation", "translation") if f not in table]
        if missing:
            raise FormatError(f"{where} is missing {', '.join(missing)}")
        if table.get("fisheye", False):
            raise FormatError(f"{where}: fisheye cameras are not supported (only the OpenCV pinhole model)")
        name = table.get("name", key)
        if not isinstance(name, str):
            raise FormatError(f"{where}: name must be a string, got {name!r}")
        width, height = _size(table["size"], f"{where} size")
        K = _array(table["matrix"], (3, 3), f"{where} matrix")
        dist = _numbers(table["distortions"], f"{where} distortions").ravel()
        rot = _numbers(table["rotation"], f"{where} rotation")
        if rot.shape not in ((3,), (3, 3)):
            raise FormatError(
                f"{where}: rotation must be a Rodrigues vector [rx, ry, rz] or a 3x3 matrix, got shape {rot.shape}"
            )
        R = _rodrigues_to_matrix(rot) if rot.shape == (3,) else rot
        t = _array(table["translation"], (3,), f"{where} translation")
        cameras.append(_camera(source, name, width=width, height=height, K=K, dist=dist, R=R, t=t))
    return _rig(source, cameras, fps)


def _numbers(value: Any, what: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{what} must be a list of numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise FormatError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def _toml_key(name: str) -> str:
    return name if _BARE_KEY.match(name) else json.dumps(name)


def _toml_floats(values: ArrayLike) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel()) + "]"


def rig_to_toml(rig: Rig) -> str:
    """The rig as a Pose2Sim / Anipose calibration TOML.

    Floats are written with ``repr`` (shortest round-trip form), so :func:`rig_from_toml` gives
    back the same cameras up to the Rodrigues conversion (about 1e-15). A camera without
    distortion gets four zeros, as Pose2Sim expects four coefficients at least. ``fps`` is not
    part of the format and is dropped.
    """
    parts = []
    for cam in rig.cameras:
        dist = cam.dist if cam.dist.size else np.zeros(4)
        K = cam.K
        parts.append(
            f"[{_toml_key(cam.name)}]\n"
            f"name = {json.dumps(cam.name)}\n"
            f"size = [{cam.width}, {cam.height}]\n"
            f"matrix = [{_toml_floats(K[0])}, {_toml_floats(K[1])}, {_toml_floats(K[2])}]\n"
            f"distortions = {_toml_floats(dist)}\n"
            f"rotation = {_toml_floats(_matrix_to_rodrigues(cam.R))}\n"
            f"translation = {_toml_floats(cam.t)}\n"
            "fisheye = false\n"
        )
    parts.append("[metadata]\nadjusted = false\nerror = 0.0\n")
    return "\n".join(parts)


def read_toml(path: str | os.PathLike[str], *, fps: float | None = None) -> Rig:
    """Read a Pose2Sim / Anipose calibration TOML file (see :func:`rig_from_toml`)."""
    return rig_from_toml(_read_text(path), fps=fps, source=str(path))


def write_toml(rig: Rig, path: str | os.PathLike[str]) -> None:
    """Write ``rig`` as a Pose2Sim / Anipose calibration TOML (atomically; see :func:`rig_to_toml`)."""
    atomic_write_bytes(path, rig_to_toml(rig).encode("utf-8"))


# -- EasyMocap (OpenCV FileStorage YAML) -----------------------------------------------------------
def _file_storage(text: str, source: str) -> Any:
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    except (cv2.error, SystemError) as exc:
        cause = exc.__cause__ if isinstance(exc, SystemError) and exc.__cause__ is not None else exc
        detail = str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__
        raise FormatError(f"{source}: not an OpenCV FileStorage YAML file ({detail})") from None
    if not fs.isOpened():
        raise FormatError(f"{source}: not an OpenCV FileStorage YAML file")
    return fs


def _names(fs: Any, source: str) -> list[str]:
    node = fs.getNode("names")
    if node.empty() or not node.isSeq() or node.size() == 0:
        raise FormatError(f"{source}: missing or empty 'names' list of cameras")
    names = []
    for i in range(node.size()):
        item = node.at(i)
        if item.isString():
            names.append(item.string())
        elif item.isInt():
            names.append(str(int(item.real())))
        else:
            raise FormatError(f"{source}: names[{i}] must be a string or an integer")
    return names


def _mat(fs: Any, key: str) -> FloatArray | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    m = node.mat()
    return None if m is None else np.asarray(m, dtype=np.float64)


def _int(fs: Any, key: str, source: str) -> int | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    value = node.real()
    if not (node.isInt() or node.isReal()) or value != round(value) or value <= 0:
        raise FormatError(f"{source}: {key} must be a positive whole number of pixels")
    return int(value)


def rig_from_easymocap(
    intri_text: str,
    extri_text: str,
    *,
    fps: float | None = None,
    width: int | None = None,
    height: int | None = None,
    intri_source: str = "intri.yml",
    extri_source: str = "extri.yml",
) -> Rig:
    """Parse EasyMocap's ``intri.yml`` and ``extri.yml``.

    Parameters
    ----------
    intri_text, extri_text : str
        The two OpenCV FileStorage YAML documents.
    fps : float or None
        Frame rate to store in the rig.
    width, height : int or None
        Image size in pixels for cameras whose ``intri.yml`` has no ``W_<name>`` / ``H_<name>``.
        A size in the file must agree with these when both are given.
    intri_source, extri_source : str
        Names used in error messages.

    Returns
    -------
    Rig
        Cameras in the order of ``intri.yml``'s ``names``. ``Rot_<name>`` (a matrix) is used where
        present, else ``R_<name>`` (Rodrigues); when both are present they must agree to 1e-6.

    Raises
    ------
    ValueError
        Naming the file, the camera and the missing or malformed entry.
    """
    if (width is None) != (height is None):
        raise ValueError("give both width and height, or neither")
    intri = _file_storage(intri_text, intri_source)
    extri = _file_storage(extri_text, extri_source)
    names = _names(intri, intri_source)
    if _mat(intri, f"K_{names[0]}") is None and _mat(intri, f"T_{names[0]}") is not None:
        raise FormatError(
            f"{intri_source}: this is an extri.yml (T_ without K_); give intri.yml first and this as extri"
        )
    extri_names = set(_names(extri, extri_source))
    cameras = []
    for name in names:
        K = _mat(intri, f"K_{name}")
        if K is None:
            raise FormatError(f"{intri_source}: camera {name!r} has no K_{name} matrix")
        K = _array(K, (3, 3), f"{intri_source}: K_{name}")
        dist = _mat(intri, f"dist_{name}")
        if dist is None:
            dist = _mat(intri, f"D_{name}")
        if dist is None:
            raise FormatError(f"{intri_source}: camera {name!r} has no dist_{name} (or D_{name}) matrix")
        W = _int(intri, f"W_{name}", intri_source)
        H = _int(intri, f"H_{name}", intri_source)
        if W is None or H is None:
            if width is None or height is None:
                raise ValueError(
                    f"{intri_source}: camera {name!r} has no image size (W_{name}, H_{name}); "
                    "give it with --width and --height (width=, height=)"
                )
            W, H = int(width), int(height)
        elif width is not None and (width, height) != (W, H):
            raise ValueError(f"{intri_source}: camera {name!r} is {W}x{H} in the file, but {width}x{height} was given")
        if name not in extri_names:
            raise FormatError(f"{extri_source}: camera {name!r} of {intri_source} is not in its names list")
        R = _extri_rotation(extri, name, extri_source)
        T = _mat(extri, f"T_{name}")
        if T is None:
            raise FormatError(f"{extri_source}: camera {name!r} has no T_{name} translation")
        t = _array(T.ravel(), (3,), f"{extri_source}: T_{name}")
        cameras.append(_camera(intri_source, name, width=W, height=H, K=K, dist=dist.ravel(), R=R, t=t))
    return _rig(intri_source, cameras, fps)


def _extri_rotation(extri: Any, name: str, source: str) -> FloatArray:
    rot = _mat(extri, f"Rot_{name}")
    rvec = _mat(extri, f"R_{name}")
    R_from_vec = None
    if rvec is not None:
        if rvec.size == 9:
            R_from_vec = _array(rvec, (3, 3), f"{source}: R_{name}")
        else:
            R_from_vec = _rodrigues_to_matrix(_array(rvec.ravel(), (3,), f"{source}: R_{name}"))
    if rot is None:
        if R_from_vec is None:
            raise FormatError(f"{source}: camera {name!r} has no R_{name} (Rodrigues) or Rot_{name} (matrix)")
        return R_from_vec
    R = _array(rot, (3, 3), f"{source}: Rot_{name}")
    if R_from_vec is not None and float(np.abs(R - R_from_vec).max()) > 1e-6:
        raise FormatError(f"{source}: camera {name!r}: R_{name} and Rot_{name} disagree")
    return R


def _write_storage(entries: Sequence[tuple[str, Any]], names: Sequence[str]) -> str:
    fs = cv2.FileStorage(
        "calibration.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML
    )
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for n in names:
        fs.write("", n)
    fs.endWriteStruct()
    for key, value in entries:
        fs.write(key, value)
    return str(fs.releaseAndGetString())


def rig_to_easymocap(rig: Rig) -> tuple[str, str]:
    """The rig as EasyMocap's ``(intri.yml, extri.yml)`` texts.

    ``intri.yml`` holds ``names``, ``K_``, ``dist_`` (1 x N; five zeros for a camera without
    distortion), ``H_`` and ``W_``; ``extri.yml`` holds ``names``, ``R_`` (3 x 1 Rodrigues),
    ``Rot_`` (3 x 3) and ``T_`` (3 x 1, metres). Doubles are written with 17 significant digits,
    so :func:`rig_from_easymocap` gives back the same cameras exactly. ``fps`` is dropped.
    """
    bad = [n for n in rig.names if not _BARE_KEY.match(n)]
    if bad:
        raise ValueError(
            f"EasyMocap keys are K_<name> etc.: camera names may hold only letters, digits, _ and -, got {bad}"
        )
    intri: list[tuple[str, Any]] = []
    extri: list[tuple[str, Any]] = []
    for cam in rig.cameras:
        dist = cam.dist if cam.dist.size else np.zeros(5)
        intri += [
            (f"K_{cam.name}", np.array(cam.K)),
            (f"dist_{cam.name}", np.array(dist).reshape(1, -1)),
            (f"H_{cam.name}", cam.height),
            (f"W_{cam.name}", cam.width),
        ]
        extri += [
            (f"R_{cam.name}", _matrix_to_rodrigues(cam.R).reshape(3, 1)),
            (f"Rot_{cam.name}", np.array(cam.R)),
            (f"T_{cam.name}", np.array(cam.t).reshape(3, 1)),
        ]
    return _write_storage(intri, rig.names), _write_storage(extri, rig.names)


def read_easymocap(
    intri_path: str | os.PathLike[str],
    extri_path: str | os.PathLike[str] | None = None,
    *,
    fps: float | None = None,
    width: int | None = None,
    height: int | None = None,
) -> Rig:
    """Read EasyMocap ``intri.yml`` + ``extri.yml`` (see :func:`rig_from_easymocap`).

    ``extri_path`` defaults to ``extri.yml`` beside ``intri_path``.
    """
    if extri_path is None:
        extri_path = Path(intri_path).with_name("extri.yml")
        if not extri_path.is_file():
            raise ValueError(f"{intri_path}: EasyMocap calibrations need the extri.yml too; give it with --extri")
    return rig_from_easymocap(
        _read_text(intri_path),
        _read_text(extri_path),
        fps=fps,
        width=width,
        height=height,
        intri_source=str(intri_path),
        extri_source=str(extri_path),
    )


def write_easymocap(rig: Rig, intri_path: str | os.PathLike[str], extri_path: str | os.PathLike[str]) -> None:
    """Write ``rig`` as EasyMocap ``intri.yml`` and ``extri.yml`` (each atomically)."""
    intri, extri = rig_to_easymocap(rig)
    atomic_write_bytes(intri_path, intri.encode("utf-8"))
    atomic_write_bytes(extri_path, extri.encode("utf-8"))


# -- Qualisys .qca.txt -------------------------------------------------------------------------------
def _attr(elem: ET.Element | None, tag: str, key: str, where: str, default: float | None = None) -> float:
    if elem is None:
        raise FormatError(f"{where} has no <{tag}> element")
    raw = elem.get(key)
    if raw is None or (default is not None and not raw.strip()):
        if default is not None:
            return default
        raise FormatError(f"{where}: <{tag}> has no {key} attribute")
    try:
        value = float(raw)
    except ValueError:
        raise FormatError(f"{where}: <{tag}> {key}={raw!r} is not a number") from None
    if not math.isfinite(value):
        raise FormatError(f"{where}: <{tag}> {key}={raw!r} is not finite")
    return value


def rig_from_qca(text: str, *, fps: float | None = None, pose2sim_distortion: bool = False, source: str = "qca") -> Rig:
    """Parse a Qualisys ``.qca.txt`` calibration (XML).

    Conventions (checked against Pose2Sim's ``calib_qca_fun`` / ``read_qca`` and its demo data):

    * Only video cameras are kept (``model`` containing "Video", or ``"none"``, as Pose2Sim does);
      they are sorted by ``serial`` in natural order, and the serial is the camera name.
    * Image size: ``fov_video`` ``right - left + 1`` by ``bottom - top + 1`` pixels.
    * Intrinsics are in sensor sub-pixels (1/64 px): ``fx = focalLengthU / 64``,
      ``cx = centerPointU / 64 - fov_video.left`` (and V / top for y). A ``video_resolution``
      attribute (``"720p"``) scales K and the size by ``res / 1080``, as Pose2Sim does.
    * Distortion: ``[radialDistortion1, radialDistortion2, tangentalDistortion1,
      tangentalDistortion2, radialDistortion3]`` taken *as they are*, dimensionless OpenCV
      coefficients. Pose2Sim divides them by 64 as well, which is wrong. On the checkerboard
      photos of its demo (``calibration/intrinsics``, 4x7 corners, 6-7 per camera), a free
      ``cv2.calibrateCamera`` (k3 fixed) finds k1 = -0.053, -0.052, -0.031, -0.047 for cam01-04,
      next to the file's -0.046 to -0.048 and far from Pose2Sim's -0.0007; with K free and the
      distortion held fixed, the file's values give an RMS reprojection error of 0.218, 0.211,
      0.222, 0.929 px against Pose2Sim's 0.292, 0.295, 0.271, 0.960 px (with
      ``findChessboardCornersSB`` on cam01, 03, 04: 0.12-0.14 px against 0.23-0.27 px, Pose2Sim's
      doing no better than no distortion at all). ``pose2sim_distortion=True`` reproduces
      Pose2Sim's values (k1 k2 p1 p2 divided by 64, no k3), to compare with TOML files it wrote.
    * Extrinsics: ``transform`` ``x, y, z`` is the optical centre in the world, in mm. With
      ``M = [[r11, r12, r13], [r21, r22, r23], [r31, r32, r33]]``, the rows of ``M`` are the
      camera's axes in the world (x right, y up in the image, z pointing back out of the lens,
      so ``r11 r12 r13`` is the first *column* of the camera-to-world rotation). The OpenCV
      world-to-camera rotation is therefore ``R = diag(1, -1, -1) @ M`` and ``t = -R @ centre``,
      which is Pose2Sim's transpose, inversion and 180 degree turn about x in one step.
    * ``viewrotation`` other than 0 is refused: Pose2Sim ignores it, and a rotated view would need
      a rotated K that no file at hand allows to check (the demo file was rotated to portrait
      beforehand; its ``source`` says ``calibration_qca_rotated``). Non-zero ``skew`` is refused too.

    Parameters
    ----------
    text : str
        The XML document.
    fps : float or None
        Frame rate to store in the rig (the file's frame rate is not part of the calibration).
    pose2sim_distortion : bool
        Divide the distortion by 64 as Pose2Sim does (only to compare with Pose2Sim's output).
    source : str
        Name used in error messages.

    Returns
    -------
    Rig

    Raises
    ------
    ValueError
        On malformed XML, a missing element or attribute, an unsupported setting or an invalid
        camera, naming the camera and the attribute.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise FormatError(f"{source}: not valid XML ({exc})") from None
    if root.tag != "calibration":
        raise FormatError(f"{source}: root element is <{root.tag}>, expected a Qualisys <calibration>")
    elems = root.findall("cameras/camera")
    if not elems:
        raise FormatError(f"{source}: no <cameras><camera> elements")
    video = [e for e in elems if (e.get("model") or "none") == "none" or "video" in (e.get("model") or "").lower()]
    if not video:
        models = sorted({e.get("model") or "?" for e in elems})
        raise FormatError(f"{source}: no video cameras (camera models: {', '.join(models)})")
    cameras = []
    for elem in sorted(video, key=lambda e: _natural_key(e.get("serial") or "")):
        serial = elem.get("serial")
        if not serial:
            raise FormatError(f"{source}: a <camera> has no serial attribute")
        where = f"{source}: camera {serial!r}"
        rotation = elem.get("viewrotation", "0")
        if rotation.strip() not in ("0", "0.0", ""):
            raise FormatError(f"{where}: viewrotation={rotation} is not supported (only 0)")
        res_attr = elem.get("video_resolution")
        scale = 1.0
        if res_attr:
            match = re.fullmatch(r"\s*(\d+)p\s*", res_attr)
            if not match:
                raise FormatError(f"{where}: video_resolution={res_attr!r}, expected e.g. '1080p'")
            scale = int(match.group(1)) / 1080.0
        fov = elem.find("fov_video")
        left = _attr(fov, "fov_video", "left", where)
        top = _attr(fov, "fov_video", "top", where)
        right = _attr(fov, "fov_video", "right", where)
        bottom = _attr(fov, "fov_video", "bottom", where)
        width_f, height_f = (right - left + 1) * scale, (bottom - top + 1) * scale
        if width_f != round(width_f) or height_f != round(height_f) or width_f <= 0 or height_f <= 0:
            raise FormatError(f"{where}: fov_video gives a non-integral or empty image size {width_f}x{height_f}")
        intr = elem.find("intrinsic")
        if _attr(intr, "intrinsic", "skew", where, default=0.0) != 0.0:
            raise FormatError(f"{where}: non-zero intrinsic skew is not supported")
        fx = _attr(intr, "intrinsic", "focalLengthU", where) / _QCA_SUBPIXELS * scale
        fy = _attr(intr, "intrinsic", "focalLengthV", where) / _QCA_SUBPIXELS * scale
        cx = (_attr(intr, "intrinsic", "centerPointU", where) / _QCA_SUBPIXELS - left) * scale
        cy = (_attr(intr, "intrinsic", "centerPointV", where) / _QCA_SUBPIXELS - top) * scale
        k1 = _attr(intr, "intrinsic", "radialDistortion1", where)
        k2 = _attr(intr, "intrinsic", "radialDistortion2", where)
        p1 = _attr(intr, "intrinsic", "tangentalDistortion1", where)
        p2 = _attr(intr, "intrinsic", "tangentalDistortion2", where)
        k3 = _attr(intr, "intrinsic", "radialDistortion3", where, default=0.0)
        if pose2sim_distortion:
            dist = np.array([k1, k2, p1, p2]) / _QCA_SUBPIXELS
        else:
            dist = np.array([k1, k2, p1, p2, k3])
        tr = elem.find("transform")
        M = np.array([[_attr(tr, "transform", f"r{i}{j}", where) for j in (1, 2, 3)] for i in (1, 2, 3)])
        centre = np.array([_attr(tr, "transform", k, where) for k in ("x", "y", "z")]) / 1000.0
        R = _FLIP_YZ @ M
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        cameras.append(
            _camera(source, serial, width=int(width_f), height=int(height_f), K=K, dist=dist, R=R, t=-R @ centre)
        )
    return _rig(source, cameras, fps)


def read_qca(path: str | os.PathLike[str], *, fps: float | None = None, pose2sim_distortion: bool = False) -> Rig:
    """Read a Qualisys ``.qca.txt`` file (see :func:`rig_from_qca`)."""
    return rig_from_qca(_read_text(path), fps=fps, pose2sim_distortion=pose2sim_distortion, source=str(path))


# -- dispatch ----------------------------------------------------------------------------------------
def detect_format(path: str | os.PathLike[str]) -> str:
    """Tell which calibration format a file holds: ``"toml"``, ``"easymocap"`` or ``"qca"``.

    By name first (``*.qca.txt``, ``*.toml``, ``*.yml`` / ``*.yaml``), then by content (an XML
    ``<calibration>``, a ``%YAML`` header, a TOML document with ``matrix`` tables).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the format cannot be told, listing the accepted ones.
    """
    p = Path(path)
    name = p.name.lower()
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    if name.endswith(".qca.txt"):
        return "qca"
    if name.endswith(".toml"):
        return "toml"
    if name.endswith((".yml", ".yaml")):
        return "easymocap"
    text = _read_text(p)
    head = text.lstrip()[:512]
    if head.startswith("<?xml") or head.startswith("<calibration"):
        return "qca"
    if head.startswith("%YAML"):
        return "easymocap"
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        doc = {}
    if any(isinstance(v, dict) and "matrix" in v for v in doc.values()):
        return "toml"
    raise ValueError(
        f"{p}: cannot tell the calibration format; expected a Pose2Sim/Anipose .toml, "
        "an EasyMocap intri.yml (with extri.yml) or a Qualisys .qca.txt"
    )


def convert(
    input_path: str | os.PathLike[str],
    *,
    fmt: str = "auto",
    extri_path: str | os.PathLike[str] | None = None,
    fps: float | None = None,
    width: int | None = None,
    height: int | None = None,
) -> Rig:
    """Read a calibration in any supported format as a :class:`Rig`.

    Parameters
    ----------
    input_path : path
        The calibration file (for EasyMocap, ``intri.yml``).
    fmt : {"auto", "toml", "easymocap", "qca"}
        Format; ``"auto"`` uses :func:`detect_format`.
    extri_path : path or None
        EasyMocap ``extri.yml`` (default: beside ``intri.yml``); refused for other formats.
    fps : float or None
        Frame rate in Hz to store in the rig; ``None`` leaves it unset.
    width, height : int or None
        Image size for EasyMocap files without ``W_`` / ``H_``; refused for the other formats,
        which always carry the size.

    Raises
    ------
    ValueError
        Naming the file and the problem (unknown format, malformed content, invalid camera).
    """
    if fmt not in ("auto", *FORMATS):
        raise ValueError(f"unknown calibration format {fmt!r}; expected auto, {', '.join(FORMATS)}")
    if fps is not None and (not math.isfinite(fps) or fps <= 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    for what, value in (("width", width), ("height", height)):
        if value is not None and (isinstance(value, bool) or int(value) != value or value <= 0):
            raise ValueError(f"{what} must be a positive whole number of pixels, got {value!r}")
    kind = detect_format(input_path) if fmt == "auto" else fmt
    if kind != "easymocap":
        if extri_path is not None:
            raise ValueError(f"{input_path}: an extri file is only used with EasyMocap input, this is {kind}")
        if width is not None or height is not None:
            raise ValueError(f"{input_path}: {kind} files carry the image size; width/height are only for EasyMocap")
    if kind == "toml":
        return read_toml(input_path, fps=fps)
    if kind == "qca":
        return read_qca(input_path, fps=fps)
    return read_easymocap(input_path, extri_path, fps=fps, width=width, height=height)


# -- videos made from the calibrated images ----------------------------------------------------------
def fit_to_video(camera: Camera, width: int, height: int) -> Camera:
    """The camera for a video made from its images by uniform scaling and centred padding.

    This is what ``ffmpeg -vf scale=W:H:force_original_aspect_ratio=decrease,pad=W:H:-1:-1``
    (letterboxing) does. The scale is ``s = min(width / w, height / h)``; the content becomes
    ``round(w s)`` x ``round(h s)`` pixels, offset by ``((width - cw) // 2, (height - ch) // 2)``.
    Pixel centres map as ``u' = (u + 0.5) cw / w - 0.5 + pad_x`` (likewise v).

    Pose2Sim's demo needs it: the calibration and the checkerboard photos are 1088x1920, but
    ``videos/cam01.mp4`` and ``cam02.mp4`` are 1080x1920, with 7 black rows at the top and the
    bottom: registering them against the 1088-wide static trial of the same camera (SIFT + RANSAC)
    gives ``u' = 0.993 u - 0.1, v' = 0.992 v + 7.2``, as this model predicts to 0.2 px.

    Parameters
    ----------
    camera : Camera
        The calibrated camera (its ``width`` x ``height`` are the calibrated images).
    width, height : int
        Size of the video frames in pixels.

    Returns
    -------
    Camera
        Same pose and distortion, K and size for the video; ``camera`` itself if the size matches.
    """
    for what, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or int(value) != value or value <= 0:
            raise ValueError(f"{what} must be a positive whole number of pixels, got {value!r}")
    width, height = int(width), int(height)
    if (width, height) == camera.size:
        return camera
    s = min(width / camera.width, height / camera.height)
    cw, ch = max(1, round(camera.width * s)), max(1, round(camera.height * s))
    pad_x, pad_y = (width - cw) // 2, (height - ch) // 2
    sx, sy = cw / camera.width, ch / camera.height
    K = camera.K.copy()
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5 + pad_x
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5 + pad_y
    return Camera(name=camera.name, width=width, height=height, K=K, dist=camera.dist, R=camera.R, t=camera.t)


def fit_image(image: NDArray[np.uint8], width: int, height: int) -> NDArray[np.uint8]:
    """An image resized and padded as :func:`services.calibration.convert.fit_to_video` models a video."""
    h, w = image.shape[:2]
    if (w, h) == (width, height):
        return image
    s = min(width / w, height / h)
    cw, ch = max(1, round(w * s)), max(1, round(h * s))
    out = np.zeros((height, width, 3), dtype=np.uint8)
    x0, y0 = (width - cw) // 2, (height - ch) // 2
    out[y0 : y0 + ch, x0 : x0 + cw] = cv2.resize(image, (cw, ch), interpolation=cv2.INTER_AREA)
    return out
