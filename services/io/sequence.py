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
import gzip
import os
import re
import shutil
import stat
import tarfile
import tempfile
import zipfile
import zlib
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


@dataclass(frozen=True)
class ArchiveLimits:
    """What an archive may hold, enforced while it is extracted (archive bombs are cut off, not unpacked).

    Attributes
    ----------
    max_members : int
        Entries (files and folders).
    max_bytes : int
        Total uncompressed bytes.
    max_ratio : float
        Uncompressed bytes per archive byte, checked once more than ``ratio_floor_bytes`` are out
        (image and video frames hardly compress; a small archive of JSON may).
    ratio_floor_bytes : int
    """

    max_members: int = 200_000
    max_bytes: int = 32 * 1024**3
    max_ratio: float = 10.0
    ratio_floor_bytes: int = 16 * 1024**2

    def __post_init__(self) -> None:
        for name in ("max_members", "max_bytes", "ratio_floor_bytes"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ArchiveLimits.{name} must be positive, got {getattr(self, name)!r}")
        if not self.max_ratio > 0:
            raise ValueError(f"ArchiveLimits.max_ratio must be positive, got {self.max_ratio!r}")


class _Budget:
    """The running totals of one extraction against its limits."""

    def __init__(self, archive: Path, limits: ArchiveLimits) -> None:
        self.archive, self.limits = archive, limits
        self.size = max(1, archive.stat().st_size)
        self.members = 0
        self.written = 0

    def member(self, name: str) -> None:
        self.members += 1
        if self.members > self.limits.max_members:
            raise FormatError(
                f"{self.archive.name}: more than {self.limits.max_members} members (at {name!r}); "
                "a sequence archive holds its frames, calibration and ground truth only"
            )

    def add(self, name: str, n: int) -> None:
        self.written += n
        lim = self.limits
        if self.written > lim.max_bytes:
            raise FormatError(
                f"{self.archive.name}: more than {lim.max_bytes} bytes uncompressed (at {name!r}); "
                "split the sequence or raise POSETRELLIS_ARCHIVE_MAX_BYTES"
            )
        if self.written > lim.ratio_floor_bytes and self.written > lim.max_ratio * self.size:
            raise FormatError(
                f"{self.archive.name}: unpacks to more than {lim.max_ratio:g} times its size (at {name!r}, "
                f"{self.written} bytes from {self.size}); frames compress far less, so this looks like an archive bomb"
            )


def _copy_member(src: Any, target: Path, name: str, budget: _Budget) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with target.open("xb") as out:
        while block := src.read(1 << 20):
            budget.add(name, len(block))
            out.write(block)


def _safe_extract(archive: Path, dest: Path, limits: ArchiveLimits | None = None) -> None:
    """Extract ``archive`` into ``dest``: regular files and folders only, inside ``dest``, within ``limits``.

    Raises
    ------
    FormatError
        Naming the member and the problem; what was extracted so far is left for the caller to remove.
    """
    lim = limits or ArchiveLimits()
    budget = _Budget(archive, lim)
    dest_resolved = dest.resolve()

    def target_of(name: str) -> Path:
        target = (dest / name).resolve()
        if target != dest_resolved and dest_resolved not in target.parents:
            raise FormatError(f"{archive.name}: member {name!r} would be written outside the archive's folder")
        return target

    name = archive.name.lower()
    if name.endswith(".zip"):
        try:
            with zipfile.ZipFile(archive) as zf:
                infos = zf.infolist()
                if len(infos) > lim.max_members:
                    budget.member(infos[lim.max_members].filename)
                for info in infos:
                    target = target_of(info.filename)
                    mode = info.external_attr >> 16
                    if stat.S_ISLNK(mode):
                        raise FormatError(
                            f"{archive.name}: member {info.filename!r} is a symbolic link; only files and folders "
                            "are allowed"
                        )
                    # zip writers often leave the type bits out (permissions only): a plain file then
                    if stat.S_IFMT(mode) not in (0, stat.S_IFREG, stat.S_IFDIR):
                        raise FormatError(
                            f"{archive.name}: member {info.filename!r} is a device or other special file; only files "
                            "and folders are allowed"
                        )
                    budget.member(info.filename)
                    if info.is_dir():
                        target.mkdir(parents=True, exist_ok=True)
                        continue
                    with zf.open(info) as src:
                        _copy_member(src, target, info.filename, budget)
        except (zipfile.BadZipFile, NotImplementedError, EOFError, zlib.error) as exc:
            raise FormatError(f"{archive.name}: not a valid zip archive ({exc})") from None
        except FileExistsError as exc:
            raise FormatError(f"{archive.name}: member {Path(str(exc.filename)).name!r} appears twice") from None
    elif name.endswith((".tar.gz", ".tgz", ".tar")):
        try:
            with tarfile.open(archive) as tf:
                # members one at a time, as the stream goes: a tar has no index to check first
                for m in tf:
                    budget.member(m.name)
                    target = target_of(m.name)
                    if m.isdir():
                        target.mkdir(parents=True, exist_ok=True)
                        continue
                    if not m.isreg():
                        raise FormatError(
                            f"{archive.name}: member {m.name!r} is a link or device; only files and folders are allowed"
                        )
                    member = tf.extractfile(m)
                    if member is None:
                        raise FormatError(f"{archive.name}: member {m.name!r} cannot be read")
                    with member:
                        _copy_member(member, target, m.name, budget)
        except FileExistsError as exc:
            raise FormatError(f"{archive.name}: member {Path(str(exc.filename)).name!r} appears twice") from None
        except (tarfile.TarError, EOFError, zlib.error, gzip.BadGzipFile) as exc:
            raise FormatError(f"{archive.name}: not a valid tar archive ({exc})") from None
    else:
        raise FormatError(f"{archive.name}: a sequence is a directory or a .zip / .tar.gz of one")


def extract_archive(
    archive: str | os.PathLike[str], dest: str | os.PathLike[str], limits: ArchiveLimits | None = None
) -> None:
    """Extract a sequence archive (``.zip``, ``.tar.gz``, ``.tgz``, ``.tar``) into the empty folder ``dest``,
    refusing links, devices, members outside ``dest`` and archives beyond ``limits`` while it goes.

    Raises
    ------
    FormatError
        Naming the archive, the member and what is wrong.
    """
    _safe_extract(Path(archive), Path(dest), limits)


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


_PNG_END = b"IEND\xaeB`\x82"


def _decode_image(path: Path) -> NDArray[np.uint8]:
    """Decode one image file completely, refusing truncated files (OpenCV decodes a cut-off JPEG with
    grey rows and only a warning, which silently moves the person's silhouette)."""
    data = path.read_bytes()
    ext = path.suffix.lower()
    png, jpeg = data.startswith(b"\x89PNG\r\n\x1a\n"), data.startswith(b"\xff\xd8")
    if ext == ".png" and png and not data.rstrip(b"\0").endswith(_PNG_END):
        raise FormatError(f"{path}: truncated PNG (no IEND chunk at its end)")
    if ext in (".jpg", ".jpeg") and jpeg and b"\xff\xd9" not in data[-64:]:
        raise FormatError(f"{path}: truncated JPEG (no end-of-image marker at its end)")
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FormatError(f"{path}: not a readable image")
    return np.asarray(img)


def _count_video_frames(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    try:
        n = 0
        while cap.grab():
            n += 1
        return n
    finally:
        cap.release()


def check_frames(seq: Sequence) -> None:
    """Decode every frame of every camera, and every empty-scene frame, not only the first: a sequence is
    accepted only if its jobs can read all of it.

    Frames must be complete images of the calibrated size; videos must decode to the frame count they
    report, the same for every camera.

    Raises
    ------
    FormatError
        Naming the file and the problem.
    """
    if seq.source == "frames":
        for cam in seq.cameras:
            for i in seq.indices:
                path = seq._frame_files[cam][i]
                img = _decode_image(path)
                _check_size(seq.rig, cam, img.shape[1], img.shape[0], path)
    else:
        counts = {}
        for cam in seq.cameras:
            path = seq._videos[cam]
            cap = cv2.VideoCapture(str(path))
            reported = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            cap.release()
            counts[cam] = _count_video_frames(path)
            if counts[cam] < reported:
                raise FormatError(f"{path}: reports {reported} frames but only {counts[cam]} decode")
        first = seq.cameras[0]
        for cam in seq.cameras[1:]:
            if counts[cam] != counts[first]:
                raise FormatError(
                    f"{seq._videos[cam]}: {counts[cam]} frames, but {seq._videos[first].name} has {counts[first]}; "
                    "every camera needs the same frames"
                )
    for cam in seq.cameras:
        folder = seq.root / "background" / cam
        if folder.is_dir():
            for p in sorted(folder.iterdir()):
                if p.suffix.lower() in _IMAGE_EXT:
                    img = _decode_image(p)
                    _check_size(seq.rig, cam, img.shape[1], img.shape[0], p)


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
