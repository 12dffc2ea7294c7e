"""Artifact storage: sequences kept under ``$POSETRELLIS_HOME/sequences/<content hash>/``.

A stored sequence is validated first, copied to a temporary folder beside its final place and
renamed, so a failure never leaves a half-written sequence; storing the same content twice
keeps one copy.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from services.io.files import FormatError
from services.io.sequence import ArchiveLimits, Sequence, check_frames, extract_archive, load_sequence


@dataclass(frozen=True)
class StoredSequence:
    content_hash: str
    path: Path
    name: str
    cameras: list[str]
    frame_count: int
    frame_indices: tuple[int, ...]
    fps: float
    has_groundtruth: bool
    size_bytes: int


def content_hash(folder: Path) -> tuple[str, int]:
    """SHA-256 over the relative paths and bytes of every file below ``folder`` (sorted), and the total size."""
    h = hashlib.sha256()
    total = 0
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        rel = p.relative_to(folder).as_posix()
        h.update(rel.encode("utf-8") + b"\0")
        with p.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
                total += len(block)
        h.update(b"\0")
    return h.hexdigest(), total


def _describe(seq: Sequence, digest: str, path: Path, name: str, size: int) -> StoredSequence:
    return StoredSequence(
        content_hash=digest,
        path=path,
        name=name,
        cameras=seq.cameras,
        frame_count=seq.n_frames,
        frame_indices=tuple(int(i) for i in seq.indices),
        fps=float(seq.rig.fps or 0.0),
        has_groundtruth=seq.groundtruth is not None,
        size_bytes=size,
    )


def _relative(message: str, root: Path, name: str) -> str:
    """A format error's message with the server's folders taken out: paths inside the sequence are
    given relative to it, the sequence itself by ``name``."""
    for folder in sorted({str(root), str(root.resolve())}, key=len, reverse=True):
        message = message.replace(folder + os.sep, "").replace(folder, name)
    return message


def store_sequence(
    source: str | os.PathLike[str], sequences_dir: Path, limits: ArchiveLimits | None = None
) -> StoredSequence:
    """Validate a sequence (directory or archive) and keep a content-addressed copy.

    An archive is extracted straight into a temporary folder under ``sequences_dir`` (within
    ``limits``), every frame is decoded (:func:`~services.io.sequence.check_frames`), and the folder
    is renamed into place; nothing of a refused sequence stays.

    Raises
    ------
    FormatError
        If the sequence is invalid, naming the file inside it (never a server folder); nothing is stored then.
    """
    src = Path(source)
    name = src.name
    for suffix in (".tar.gz", ".tgz", ".zip", ".tar"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    sequences_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".incoming-", dir=sequences_dir))
    unpacked = tmp / "seq"
    try:
        try:
            if src.is_file():
                unpacked.mkdir()
                extract_archive(src, unpacked, limits)
            else:
                shutil.copytree(src, unpacked)
            seq = load_sequence(unpacked)
            try:
                check_frames(seq)
            finally:
                seq.close()
        except FormatError as exc:
            raise FormatError(_relative(str(exc), unpacked, src.name)) from None
        stored = seq.root
        digest, size = content_hash(stored)
        final = sequences_dir / digest
        described = _describe(seq, digest, final, name, size)
        if not final.exists():
            try:
                os.replace(stored, final)
            except OSError:
                if not final.exists():
                    raise
        return described
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
