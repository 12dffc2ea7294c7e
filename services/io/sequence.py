"""Reading and writing sequences: the on-disk format every part of posetrellis shares.

A sequence is a directory (or a ``.zip`` / ``.tar.gz`` / ``.tgz`` of one, with the files at its
top level or inside one folder)::

    calibration.json                       the rig (see services.io.calibration), fps required
    frames/<camera>/<index:06d>.png|jpg    images, one folder per camera, or instead
    videos/<camera>.mp4|avi                one video per camera (frame i is index i)
    background/<camera>/*.png|jpg          optional empty-scene frames
    groundtruth.json                       optional: the 8 joints of each person per frame
    groundtruth_angles.json                optional: true 13-DOF angles and roots (written by synth)
    masks/<camera>/<index:06d>.png         optional: true person silhouettes (non-zero = person)

Every camera must have the same frame indices. ``groundtruth.json``::

    {"joints": ["torso", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist"],
     "frames": [{"index": 0, "people": [{"id": 0, "positions": [[x, y, z], ... 8 rows]}]}]}
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tarfile
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from services.body.model import JOINT_NAMES, POSE_NAMES
from services.geometry.camera import Rig
from services.io.calibration import read_calibration
from services.io.files import FormatError, atomic_write_bytes, read_json, write_json

_FRAME_RE = re.compile(r"^(\d{6})\.(png|jpg|jpeg)$", re.IGNORECASE)
_VIDEO_EXT = (".mp4", ".avi")
_IMAGE_EXT = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True)
class GroundTruth:
    """True joint positions: ``positions[index][person_id]`` is an ``(8, 3)`` array in metres."""

    positions: dict[int, dict[int, NDArray[np.float64]]]

    def people(self, index: int) -> dict[int, NDArray[np.float64]]:
        """The people of one frame (empty if the frame has no ground truth)."""
        return self.positions.get(index, {})

    def to_dict(self) -> dict[str, Any]:
        """The ``groundtruth.json`` document."""
        return {
            "joints": list(JOINT_NAMES),
            "frames": [
                {
                    "index": int(i),
                    "people": [
                        {"id": int(pid), "positions": np.asarray(p).tolist()} for pid, p in sorted(people.items())
                    ],
                }
                for i, people in sorted(self.positions.items())
            ],
        }

    @classmethod
    def from_dict(cls, doc: Any, where: str = "groundtruth.json") -> GroundTruth:
        """Parse and validate a ``groundtruth.json`` document."""
        if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
            raise FormatError(f'{where}: expected an object with "joints" and a "frames" list')
        if list(doc.get("joints", [])) != list(JOINT_NAMES):
            raise FormatError(f"{where}: joints must be {list(JOINT_NAMES)} in this order, got {doc.get('joints')}")
        out: dict[int, dict[int, NDArray[np.float64]]] = {}
        for k, fr in enumerate(doc["frames"]):
            if (
                not isinstance(fr, dict)
                or not isinstance(fr.get("index"), int)
                or not isinstance(fr.get("people"), list)
            ):
                raise FormatError(f'{where}: frames[{k}] needs an integer "index" and a "people" list')
            people: dict[int, NDArray[np.float64]] = {}
            for person in fr["people"]:
                if not isinstance(person, dict) or not isinstance(person.get("id"), int):
                    raise FormatError(f'{where}: frame {fr["index"]}: each person needs an integer "id"')
                try:
                    pos = np.asarray(person.get("positions"), dtype=np.float64)
                except (TypeError, ValueError):
                    pos = np.zeros(0)
                if pos.shape != (len(JOINT_NAMES), 3) or not np.all(np.isfinite(pos)):
                    raise FormatError(
                        f"{where}: frame {fr['index']} person {person['id']}: positions must be 8 finite "
                        f"[x, y, z] rows (metres), got shape {pos.shape}"
                    )
                people[person["id"]] = pos
            if fr["index"] in out:
                raise FormatError(f"{where}: frame index {fr['index']} appears twice")
            out[fr["index"]] = people
        return cls(positions=out)


@dataclass
class Sequence:
    """An opened, validated sequence.

    Attributes
    ----------
    root : Path
        The sequence directory (a temporary extraction for archives).
    rig : Rig
        The calibration; ``rig.fps`` is set.
    indices : list of int
        Frame indices, ascending, the same for every camera.
    source : str
        ``"frames"`` or ``"videos"``.
    groundtruth : GroundTruth or None
    """

    root: Path
    rig: Rig
    indices: list[int]
    source: str
    groundtruth: GroundTruth | None = None
    _frame_files: dict[str, dict[int, Path]] = field(default_factory=dict, repr=False)
    _videos: dict[str, Path] = field(default_factory=dict, repr=False)
    _captures: dict[str, tuple[Any, int]] = field(default_factory=dict, repr=False)

    @property
    def cameras(self) -> list[str]:
        """Camera names in rig order."""
        return self.rig.names

    @property
    def n_frames(self) -> int:
        return len(self.indices)

    @property
    def has_masks(self) -> bool:
        """Whether ``masks/`` holds a mask for every camera's first frame."""
        return all(self.mask_path(c, self.indices[0]).exists() for c in self.cameras)

    def mask_path(self, camera: str, index: int) -> Path:
        return self.root / "masks" / camera / f"{index:06d}.png"

    def read_frame(self, camera: str, index: int) -> NDArray[np.uint8]:
        """The image of one camera at one frame index: ``(H, W, 3)`` uint8, BGR (OpenCV order)."""
        self.rig[camera]
        if index not in self._index_set:
            raise ValueError(f"frame index {index} is not in this sequence ({self.indices[0]}..{self.indices[-1]})")
        if self.source == "frames":
            path = self._frame_files[camera][index]
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise FormatError(f"{path}: not a readable image")
            return np.asarray(img, dtype=np.uint8)
        return self._read_video_frame(camera, index)

    @property
    def _index_set(self) -> set[int]:
        return set(self.indices)

    def _read_video_frame(self, camera: str, index: int) -> NDArray[np.uint8]:
        cap, pos = self._captures.get(camera, (None, 0))
        if cap is None or index < pos:
            if cap is not None:
                cap.release()
            cap = cv2.VideoCapture(str(self._videos[camera]))
            pos = 0
        img = None
        while pos <= index:
            ok, img = cap.read()
            if not ok:
                cap.release()
                self._captures.pop(camera, None)
                raise FormatError(f"{self._videos[camera]}: could not decode frame {pos}")
            pos += 1
        self._captures[camera] = (cap, pos)
        return np.asarray(img, dtype=np.uint8)

    def read_mask(self, camera: str, index: int) -> NDArray[np.bool_]:
        """The true person mask ``(H, W)`` bool of one camera and frame (``masks/``)."""
        path = self.mask_path(camera, index)
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise FormatError(f"{path}: missing or not a readable image")
        out: NDArray[np.bool_] = m > 0
        return out

    def background_frames(self, camera: str) -> list[NDArray[np.uint8]]:
        """Empty-scene frames of one camera (``background/<camera>/``), possibly none."""
        folder = self.root / "background" / camera
        if not folder.is_dir():
            return []
        out = []
        for p in sorted(folder.iterdir()):
            if p.suffix.lower() in _IMAGE_EXT:
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if img is None:
                    raise FormatError(f"{p}: not a readable image")
                out.append(np.asarray(img, dtype=np.uint8))
        return out

    def close(self) -> None:
        for cap, _ in self._captures.values():
            cap.release()
        self._captures.clear()


def _find_root(folder: Path) -> Path:
    if (folder / "calibration.json").is_file():
        return folder
    subdirs = [p for p in folder.iterdir() if p.is_dir() and not p.name.startswith((".", "__MACOSX"))]
    if len(subdirs) == 1 and (subdirs[0] / "calibration.json").is_file():
        return subdirs[0]
    raise FormatError(f"{folder}: no calibration.json at the top level (or inside a single folder)")


def _safe_extract(archive: Path, dest: Path) -> None:
    dest_resolved = dest.resolve()

    def check(name: str) -> None:
        target = (dest / name).resolve()
        if target != dest_resolved and dest_resolved not in target.parents:
            raise FormatError(f"{archive}: member {name!r} would be written outside the archive's folder")

    name = archive.name.lower()
    if name.endswith(".zip"):
        try:
            with zipfile.ZipFile(archive) as zf:
                for member in zf.namelist():
                    check(member)
                zf.extractall(dest)
        except zipfile.BadZipFile as exc:
            raise FormatError(f"{archive}: not a valid zip archive ({exc})") from None
    elif name.endswith((".tar.gz", ".tgz", ".tar")):
        try:
            with tarfile.open(archive) as tf:
                for m in tf.getmembers():
                    check(m.name)
                    if m.issym() or m.islnk() or m.isdev():
                        raise FormatError(
                            f"{archive}: member {m.name!r} is a link or device; only files and folders are allowed"
                        )
                tf.extractall(dest, filter="data")
        except tarfile.TarError as exc:
            raise FormatError(f"{archive}: not a valid tar archive ({exc})") from None
    else:
        raise FormatError(f"{archive}: a sequence is a directory or a .zip / .tar.gz of one")


def load_sequence(root: str | os.PathLike[str]) -> Sequence:
    """Open and validate a sequence directory (see the module docstring for the format).

    Raises
    ------
    FormatError
        Naming the file or folder and what is wrong with it.
    """
    folder = Path(root)
    if not folder.exists():
        raise FormatError(f"{folder}: no such sequence directory")
    if not folder.is_dir():
        raise FormatError(f"{folder}: a sequence is a directory or a .zip / .tar.gz of one")
    folder = _find_root(folder)
    rig = read_calibration(folder / "calibration.json", require_fps=True)
    frames_dir, videos_dir = folder / "frames", folder / "videos"
    frame_files: dict[str, dict[int, Path]] = {}
    videos: dict[str, Path] = {}
    if frames_dir.is_dir():
        source = "frames"
        for cam in rig.names:
            cdir = frames_dir / cam
            if not cdir.is_dir():
                raise FormatError(f"{folder}: frames/{cam}/ is missing (calibration.json names camera {cam!r})")
            files = {}
            for p in cdir.iterdir():
                m = _FRAME_RE.match(p.name)
                if m:
                    files[int(m.group(1))] = p
            if not files:
                raise FormatError(f"{cdir}: no frames named <index:06d>.png or .jpg")
            frame_files[cam] = files
        first = rig.names[0]
        ref = set(frame_files[first])
        for cam in rig.names[1:]:
            other = set(frame_files[cam])
            if other != ref:
                missing = sorted(ref - other)[:5]
                extra = sorted(other - ref)[:5]
                raise FormatError(
                    f"{folder}: camera {cam!r} has different frame indices than {first!r} "
                    f"(missing {missing}, extra {extra}); every camera needs the same frames"
                )
        indices = sorted(ref)
        for cam in rig.names:
            img = cv2.imread(str(frame_files[cam][indices[0]]), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise FormatError(f"{frame_files[cam][indices[0]]}: not a readable image")
            _check_size(rig, cam, img.shape[1], img.shape[0], frame_files[cam][indices[0]])
    elif videos_dir.is_dir():
        source = "videos"
        counts = []
        for cam in rig.names:
            path = next(
                (videos_dir / f"{cam}{ext}" for ext in _VIDEO_EXT if (videos_dir / f"{cam}{ext}").is_file()), None
            )
            if path is None:
                raise FormatError(f"{folder}: videos/{cam}.mp4 (or .avi) is missing")
            cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                raise FormatError(f"{path}: cannot be opened as a video")
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            cap.release()
            _check_size(rig, cam, w, h, path)
            if n <= 0:
                raise FormatError(f"{path}: the video reports no frames")
            videos[cam] = path
            counts.append(n)
        indices = list(range(min(counts)))
    else:
        raise FormatError(f"{folder}: neither frames/ nor videos/ found")
    gt = None
    gt_path = folder / "groundtruth.json"
    if gt_path.is_file():
        gt = GroundTruth.from_dict(read_json(gt_path), str(gt_path))
        unknown = sorted(set(gt.positions) - set(indices))
        if unknown:
            raise FormatError(f"{gt_path}: frame indices {unknown[:5]} are not frames of the sequence")
    return Sequence(
        root=folder, rig=rig, indices=indices, source=source, groundtruth=gt, _frame_files=frame_files, _videos=videos
    )


def _check_size(rig: Rig, cam: str, w: int, h: int, path: Path) -> None:
    c = rig[cam]
    if (w, h) != (c.width, c.height):
        raise FormatError(f"{path}: image is {w}x{h} but calibration.json says camera {cam!r} is {c.width}x{c.height}")


@contextlib.contextmanager
def open_sequence(path: str | os.PathLike[str]) -> Iterator[Sequence]:
    """Open a sequence directory or archive for the duration of a ``with`` block.

    Archives are extracted (safely: no member may leave the folder, no links) into a temporary
    folder that is removed afterwards.
    """
    p = Path(path)
    tmp: str | None = None
    try:
        if p.is_file():
            tmp = tempfile.mkdtemp(prefix="posetrellis-seq-")
            _safe_extract(p, Path(tmp))
            seq = load_sequence(tmp)
        else:
            seq = load_sequence(p)
        try:
            yield seq
        finally:
            seq.close()
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def write_image(path: str | os.PathLike[str], image: NDArray[Any], jpeg_quality: int | None = None) -> None:
    """Write an image (PNG, or JPEG when the name ends in .jpg) atomically."""
    p = Path(path)
    ext = ".jpg" if p.suffix.lower() in (".jpg", ".jpeg") else ".png"
    params = [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)] if ext == ".jpg" and jpeg_quality else []
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image), params)
    if not ok:
        raise ValueError(f"could not encode image for {p}")
    atomic_write_bytes(p, buf.tobytes())


def write_groundtruth(gt: GroundTruth, path: str | os.PathLike[str]) -> None:
    """Write ``groundtruth.json`` atomically."""
    write_json(path, gt.to_dict())


@dataclass(frozen=True)
class TruePoses:
    """True 13-DOF poses (``groundtruth_angles.json``, written by synth).

    Attributes
    ----------
    poses : dict of frame index to dict of person id to ((13,) radians, (3,) metres) tuples
    bodies : dict of person id to dict
        Each person's body dimensions (fields of :class:`services.body.model.BodyModel`).
    """

    poses: dict[int, dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]]
    bodies: dict[int, dict[str, Any]]

    def people(self, index: int) -> dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]:
        return self.poses.get(index, {})


def read_true_poses(folder: str | os.PathLike[str]) -> TruePoses | None:
    """Read a sequence folder's ``groundtruth_angles.json``; None when it has none."""
    path = Path(folder) / "groundtruth_angles.json"
    if not path.exists():
        return None
    doc = read_json(path)
    where = str(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise FormatError(f'{where}: expected an object with a "frames" list')
    if list(doc.get("pose_names", [])) != list(POSE_NAMES):
        raise FormatError(f"{where}: pose_names must be {list(POSE_NAMES)}")
    bodies = {int(p["id"]): dict(p.get("body") or {}) for p in doc.get("people", []) if isinstance(p, dict)}
    out: dict[int, dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]] = {}
    for fr in doc["frames"]:
        people = {}
        for person in fr.get("people", []):
            angles = np.asarray(person.get("angles"), dtype=np.float64)
            root = np.asarray(person.get("root"), dtype=np.float64)
            if angles.shape != (len(POSE_NAMES),) or root.shape != (3,):
                raise FormatError(f"{where}: frame {fr.get('index')}: each person needs 13 angles and a 3D root")
            people[int(person["id"])] = (angles, root)
        out[int(fr["index"])] = people
    return TruePoses(poses=out, bodies=bodies)
