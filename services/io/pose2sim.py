"""A Pose2Sim project folder as a posetrellis sequence (``posetrellis import pose2sim DIR --out SEQ``).

A Pose2Sim project holds ``Config.toml``, ``calibration/`` (a Qualisys ``*.qca.txt`` and/or a
Pose2Sim / Anipose ``*.toml``), ``videos/<camera>.mp4`` and, once Pose2Sim has run,
``pose-3d/*.trc`` (the demo ships it as ``reference_pose3d_markerless/*.trc``). Three things a new
user trips over are handled here, each explicitly and reported:

* **Camera names.** Calibrations name the cameras ``cam_01`` (Pose2Sim's TOML) or by serial
  (Qualisys), the videos ``cam01.mp4``. A calibration camera is matched to the video whose name is
  the same once case and everything but letters and digits are dropped, else to the one with the
  same number; the sequence's cameras take the videos' names. A camera without a video, or a video
  without a camera, is refused with both lists.
* **Frame sizes.** A video whose size differs from its calibration (the demo's ``cam01`` and
  ``cam02`` are 1080 wide against 1088) is taken as the calibrated images scaled uniformly and
  padded to centre (:func:`services.calibration.convert.fit_to_video`, which registration of the
  demo's videos against its static trial confirms to 0.2 px); K and the principal point are
  adjusted and the change is reported. A mismatch that such a scaling cannot explain (padding of
  more than 2 % of a side) is refused: the video was cropped or is another camera's.
* **Which calibration.** The Qualisys file is preferred when both exist: Pose2Sim's TOML of it has
  the distortion divided by 64 (a Pose2Sim bug, :func:`services.calibration.convert.rig_from_qca`).

Pose2Sim's TRC is copied to ``reference/`` of the sequence, never as ``groundtruth.json``: it is
another system's estimate, not ground truth.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.calibration.convert import fit_image, fit_to_video, read_qca, read_toml
from services.geometry.camera import Camera, Rig
from services.io.calibration import write_calibration
from services.io.files import FormatError, write_json

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
MAX_PAD_FRACTION = 0.02
"""The most padding, as a fraction of a side, that a size mismatch may need to be taken as letterboxing."""


@dataclass(frozen=True)
class CameraImport:
    """How one calibrated camera became a camera of the sequence.

    Attributes
    ----------
    calibration_name : str, the camera's name in the calibration
    name : str, its name in the sequence (the video's file name without its suffix)
    video : Path
    video_size, calibration_size : (width, height) pixels
    frames : int, the video's frame count
    camera : Camera, fitted to the video's size
    change : str or None, what was done about a size mismatch (None when the sizes agree)
    """

    calibration_name: str
    name: str
    video: Path
    video_size: tuple[int, int]
    calibration_size: tuple[int, int]
    frames: int
    camera: Camera
    change: str | None


@dataclass(frozen=True)
class Pose2SimProject:
    """A Pose2Sim project read for import.

    Attributes
    ----------
    root : Path
    calibration : Path, the calibration file used
    cameras : tuple of CameraImport, in calibration order
    fps : float, Hz (Config.toml's frame_rate when a number, else the videos')
    frames : int, the frames every video has (the shortest video's count)
    reference : Path or None, Pose2Sim's own 3D output (the unfiltered TRC when there are several)
    notes : tuple of str, everything the import decided, one line each
    """

    root: Path
    calibration: Path
    cameras: tuple[CameraImport, ...]
    fps: float
    frames: int
    reference: Path | None
    notes: tuple[str, ...] = field(default=())

    @property
    def rig(self) -> Rig:
        """The cameras fitted to their videos, named as the videos, with the frame rate."""
        return Rig(cameras=tuple(c.camera for c in self.cameras), fps=self.fps)


def is_pose2sim_project(path: str | os.PathLike[str]) -> bool:
    """Whether a folder looks like a Pose2Sim project (``Config.toml``, ``calibration/``, ``videos/``)."""
    p = Path(path)
    return p.is_dir() and (p / "Config.toml").is_file() and (p / "calibration").is_dir() and (p / "videos").is_dir()


def canonical_name(name: str) -> str:
    """A camera or file name with case and everything but letters and digits dropped (``cam_01`` -> ``cam01``)."""
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _number(name: str) -> int | None:
    digits = re.findall(r"\d+", name)
    return int(digits[-1]) if digits else None


def match_cameras(calibration_names: list[str], video_names: list[str]) -> dict[str, str]:
    """Each calibration camera's video: the same canonical name, else the same number.

    Raises
    ------
    ValueError
        If a camera has no video or two, or a video is left over, with both lists.
    """
    by_canon = {canonical_name(v): v for v in video_names}
    out: dict[str, str] = {}
    for c in calibration_names:
        if canonical_name(c) in by_canon:
            out[c] = by_canon[canonical_name(c)]
    left = [c for c in calibration_names if c not in out]
    free = [v for v in video_names if v not in out.values()]
    for c in left:
        n = _number(c)
        hits = [v for v in free if n is not None and _number(v) == n]
        if len(hits) == 1:
            out[c] = hits[0]
            free.remove(hits[0])
    missing = [c for c in calibration_names if c not in out]
    if missing or free:
        raise ValueError(
            f"cannot match the calibration's cameras ({', '.join(calibration_names)}) to the videos "
            f"({', '.join(video_names)}): "
            + "; ".join(
                ([f"no video for {', '.join(missing)}"] if missing else [])
                + ([f"no camera for {', '.join(free)}"] if free else [])
            )
        )
    return out


def describe_fit(before: Camera, after: Camera) -> str:
    """One line saying how :func:`fit_to_video` changed a camera."""
    w, h = before.size
    vw, vh = after.size
    s = min(vw / w, vh / h)
    cw, ch = max(1, round(w * s)), max(1, round(h * s))
    pad_x, pad_y = (vw - cw) // 2, (vh - ch) // 2
    pad = []
    if pad_x:
        pad.append(f"{pad_x} columns left, {vw - cw - pad_x} right")
    if pad_y:
        pad.append(f"{pad_y} rows top, {vh - ch - pad_y} bottom")
    return (
        f"video {vw}x{vh}, calibration {w}x{h}: taken as the calibrated image scaled by {s:.4f}"
        + (f" and padded {' and '.join(pad)}" if pad else "")
        + f"; fx {before.K[0, 0]:.1f} -> {after.K[0, 0]:.1f}, fy {before.K[1, 1]:.1f} -> {after.K[1, 1]:.1f}, "
        f"cx {before.K[0, 2]:.1f} -> {after.K[0, 2]:.1f}, cy {before.K[1, 2]:.1f} -> {after.K[1, 2]:.1f} px"
    )


def _check_letterbox(camera: Camera, width: int, height: int, where: str) -> None:
    s = min(width / camera.width, height / camera.height)
    pad_x = width - round(camera.width * s)
    pad_y = height - round(camera.height * s)
    if pad_x > MAX_PAD_FRACTION * width or pad_y > MAX_PAD_FRACTION * height:
        raise ValueError(
            f"{where}: video {width}x{height} against calibration {camera.width}x{camera.height} would need "
            f"{pad_x} columns and {pad_y} rows of padding after uniform scaling: not a rescaled calibration image "
            "(cropped, or another camera's); calibrate the video's own size"
        )


def _video_info(path: Path) -> tuple[int, int, int, float]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise FormatError(f"{path}: cannot be opened as a video")
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        cap.release()
    if w <= 0 or h <= 0 or n <= 0:
        raise FormatError(f"{path}: the video reports no frames")
    return w, h, n, fps


def _config_fps(root: Path) -> float | None:
    try:
        doc = tomllib.loads((root / "Config.toml").read_text(encoding="utf-8-sig"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return None
    rate = doc.get("project", {}).get("frame_rate")
    return float(rate) if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0 else None


def find_calibration(root: Path, prefer: str = "qca") -> Path:
    """The project's calibration file: a ``*.qca.txt`` or a ``*.toml`` in ``calibration/``, ``prefer`` first."""
    if prefer not in ("qca", "toml"):
        raise ValueError(f"prefer must be 'qca' or 'toml', got {prefer!r}")
    found = {
        "qca": sorted((root / "calibration").glob("*.qca.txt")),
        "toml": sorted((root / "calibration").glob("*.toml")),
    }
    order = [prefer, "toml" if prefer == "qca" else "qca"]
    for kind in order:
        if found[kind]:
            return found[kind][0]
    raise ValueError(f"{root}: no calibration/*.qca.txt or calibration/*.toml")


def read_pose2sim_project(
    path: str | os.PathLike[str], *, calibration: str | os.PathLike[str] | None = None, prefer: str = "qca"
) -> Pose2SimProject:
    """Read a Pose2Sim project: its calibration matched to its videos and fitted to their sizes.

    Parameters
    ----------
    path : the project folder
    calibration : path or None, the calibration file to use (default :func:`find_calibration`)
    prefer : {"qca", "toml"}, which calibration to take when both exist

    Raises
    ------
    ValueError
        If it is not a Pose2Sim project, a camera and the videos do not match, or a size mismatch is
        not a rescaling; the message names what.
    """
    root = Path(path)
    if not is_pose2sim_project(root):
        raise ValueError(f"{root}: not a Pose2Sim project (expected Config.toml, calibration/ and videos/)")
    calib = Path(calibration) if calibration is not None else find_calibration(root, prefer)
    rig0 = read_qca(calib) if calib.name.lower().endswith(".qca.txt") else read_toml(calib)
    notes = [f"calibration {calib.relative_to(root) if calib.is_relative_to(root) else calib}"]
    if calib.name.lower().endswith(".qca.txt"):
        notes[0] += " (Qualisys; its distortion as written, not Pose2Sim's TOML which divides it by 64)"
    videos = {p.stem: p for p in sorted((root / "videos").iterdir()) if p.suffix.lower() in VIDEO_SUFFIXES}
    if not videos:
        raise ValueError(f"{root}: videos/ holds no {', '.join(VIDEO_SUFFIXES)} file")
    mapping = match_cameras(list(rig0.names), list(videos))
    cams: list[CameraImport] = []
    rates = []
    for cam in rig0.cameras:
        video = videos[mapping[cam.name]]
        w, h, n, video_fps = _video_info(video)
        rates.append(video_fps)
        renamed = Camera(name=video.stem, width=cam.width, height=cam.height, K=cam.K, dist=cam.dist, R=cam.R, t=cam.t)
        change = None
        if (w, h) != cam.size:
            _check_letterbox(cam, w, h, f"{video}")
            fitted = fit_to_video(renamed, w, h)
            change = describe_fit(renamed, fitted)
            renamed = fitted
        cams.append(CameraImport(cam.name, video.stem, video, (w, h), cam.size, n, renamed, change))
        notes.append(
            f"camera {cam.name} -> videos/{video.name} (as {video.stem}): "
            + (change or f"{w}x{h} as calibrated")
            + f", {n} frames"
        )
    rate = _config_fps(root) or (rates[0] if rates and rates[0] > 0 else None)
    if rate is None:
        raise ValueError(f"{root}: no frame rate in Config.toml's [project] frame_rate nor in the videos")
    fps = float(rate)
    if any(r > 0 and abs(r - fps) > 1e-3 for r in rates):
        notes.append(f"videos report {', '.join(f'{r:g}' for r in rates)} fps; using {fps:g}")
    frames = min(c.frames for c in cams)
    if any(c.frames != frames for c in cams):
        notes.append(
            f"videos have {', '.join(str(c.frames) for c in cams)} frames; the sequence uses the first {frames}"
        )
    trcs = sorted(root.glob("pose-3d/*.trc")) + sorted(root.glob("reference_pose3d*/*.trc"))
    plain = [t for t in trcs if "filt" not in t.name] or trcs
    reference = plain[0] if plain else None
    if reference is not None:
        notes.append(f"Pose2Sim's own estimate {reference.relative_to(root)} copied to reference/ (not ground truth)")
    return Pose2SimProject(root, calib, tuple(cams), float(fps), frames, reference, tuple(notes))


def extrinsic_backgrounds(project: Pose2SimProject) -> dict[str, NDArray[np.uint8]]:
    """Each camera's extrinsic calibration photo (``calibration/extrinsics``), fitted to its video's size.

    The photos show the scene when the cameras were calibrated, usually empty of people.

    Raises
    ------
    ValueError
        If a camera has no readable photo.
    """
    import cv2

    photos = {
        canonical_name(p.stem.removesuffix("_ext")): p
        for p in sorted((project.root / "calibration" / "extrinsics").glob("*"))
        if p.suffix.lower() in (".png", ".jpg", ".jpeg")
    }
    out = {}
    for c in project.cameras:
        photo = photos.get(canonical_name(c.name)) or photos.get(canonical_name(c.calibration_name))
        img = cv2.imread(str(photo)) if photo is not None else None
        if img is None:
            raise ValueError(f"{project.root}: no extrinsic calibration photo for camera {c.name!r}")
        out[c.name] = fit_image(np.asarray(img, dtype=np.uint8), c.camera.width, c.camera.height)
    return out


def import_pose2sim(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    calibration: str | os.PathLike[str] | None = None,
    prefer: str = "qca",
    background: str = "none",
) -> Pose2SimProject:
    """Write a Pose2Sim project as a sequence folder (the README's sequence format).

    ``out`` gets ``calibration.json`` (the fitted rig), ``videos/<camera>`` (the project's videos,
    copied), ``reference/`` (Pose2Sim's TRC, if any), optionally ``background/`` and ``import.json``
    (what was decided: :attr:`Pose2SimProject.notes`, the cameras and their size changes). Written to a
    temporary folder beside ``out`` and renamed, so nothing half-written is left.

    Parameters
    ----------
    background : {"none", "extrinsics"}
        ``"extrinsics"`` writes the extrinsic calibration photos (``calibration/extrinsics``, an empty
        scene when they were taken), fitted to each video's size, as ``background/``.

    Raises
    ------
    ValueError
        As :func:`read_pose2sim_project`; also if ``out`` exists or a background photo is missing.
    """
    import cv2

    if background not in ("none", "extrinsics"):
        raise ValueError(f"background must be 'none' or 'extrinsics', got {background!r}")
    target = Path(out)
    if target.exists():
        raise ValueError(f"{target}: already exists; choose a new folder for the sequence")
    project = read_pose2sim_project(path, calibration=calibration, prefer=prefer)
    notes = list(project.notes)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        write_calibration(project.rig, tmp / "calibration.json")
        (tmp / "videos").mkdir()
        for c in project.cameras:
            shutil.copyfile(c.video, tmp / "videos" / f"{c.name}{c.video.suffix.lower()}")
        if project.reference is not None:
            (tmp / "reference").mkdir()
            shutil.copyfile(project.reference, tmp / "reference" / project.reference.name)
        if background == "extrinsics":
            for name, image in extrinsic_backgrounds(project).items():
                (tmp / "background" / name).mkdir(parents=True)
                cv2.imwrite(str(tmp / "background" / name / "000000.png"), image)
            notes.append("background/ from the extrinsic calibration photos (the room may have changed since)")
        write_json(tmp / "import.json", import_document(project, notes))
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Pose2SimProject(
        project.root, project.calibration, project.cameras, project.fps, project.frames, project.reference, tuple(notes)
    )


def import_document(project: Pose2SimProject, notes: list[str] | None = None) -> dict[str, Any]:
    """``import.json``: where the sequence came from and every decision of the import."""
    return {
        "source": str(project.root),
        "format": "pose2sim",
        "calibration": str(project.calibration),
        "fps": project.fps,
        "frames": project.frames,
        "reference": None if project.reference is None else f"reference/{project.reference.name}",
        "cameras": [
            {
                "calibration_name": c.calibration_name,
                "name": c.name,
                "video": str(c.video),
                "video_size": list(c.video_size),
                "calibration_size": list(c.calibration_size),
                "frames": c.frames,
                "size_change": c.change,
            }
            for c in project.cameras
        ],
        "notes": list(project.notes if notes is None else notes),
    }
