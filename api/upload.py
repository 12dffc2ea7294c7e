"""Streaming a multipart upload to a file: the body is read block by block, after authentication, with a
running byte limit, and only the field ``file`` is kept (written to disk as it comes, never held whole)."""

from __future__ import annotations

import re
from collections.abc import AsyncIterator
from pathlib import Path
from typing import BinaryIO

from fastapi import HTTPException
from python_multipart.multipart import MultipartParseError, MultipartParser, parse_options_header

ARCHIVE_SUFFIXES = (".zip", ".tar.gz", ".tgz")
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def archive_name(filename: str) -> str:
    """A safe file name for the upload (its base name, odd characters replaced), or a 422 unless it names
    a ``.zip`` or ``.tar.gz``."""
    base = filename.replace("\\", "/").rsplit("/", 1)[-1]
    safe = _SAFE.sub("_", base).lstrip(".")[-120:] or "upload"
    if not safe.lower().endswith(ARCHIVE_SUFFIXES):
        raise HTTPException(422, f"upload a .zip or .tar.gz of a sequence folder, got {base!r}")
    return safe


class _FilePart:
    """The callbacks of python-multipart's push parser: headers of each part, the ``file`` part's bytes."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.headers: dict[bytes, bytes] = {}
        self._field = b""
        self._value = b""
        self.path: Path | None = None
        self.out: BinaryIO | None = None
        self.in_file = False
        self.problem: str | None = None

    def on_part_begin(self) -> None:
        self.headers, self._field, self._value = {}, b"", b""

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def on_header_end(self) -> None:
        self.headers[self._field.lower()] = self._value
        self._field, self._value = b"", b""

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self.headers.get(b"content-disposition", b""))
        name = options.get(b"name", b"").decode("utf-8", "replace")
        if name != "file":
            self.problem = self.problem or f"unknown form field {name!r}: send only the archive, as the field 'file'"
            return
        if self.path is not None:
            self.problem = self.problem or "send one archive per upload (the field 'file' came twice)"
            return
        try:
            fname = archive_name(options.get(b"filename", b"").decode("utf-8", "replace"))
        except HTTPException as exc:
            self.problem = self.problem or str(exc.detail)
            return
        self.path = self.folder / fname
        self.out = self.path.open("xb")
        self.in_file = True

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self.in_file and self.out is not None:
            self.out.write(data[start:end])

    def on_part_end(self) -> None:
        self.in_file = False

    def close(self) -> None:
        if self.out is not None:
            self.out.close()


async def receive_archive(content_type: str, stream: AsyncIterator[bytes], folder: Path, limit: int) -> Path:
    """Write the ``file`` field of a ``multipart/form-data`` body to ``folder``; returns its path.

    Raises
    ------
    HTTPException
        413 once more than ``limit`` bytes arrive, 422 for a body that is not a multipart upload of one
        ``.zip`` / ``.tar.gz`` in the field ``file``.
    """
    kind, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if kind != b"multipart/form-data" or not boundary:
        raise HTTPException(
            422, "send the sequence as multipart/form-data with the archive in the field 'file' (curl -F file=@seq.zip)"
        )
    part = _FilePart(folder)
    parser = MultipartParser(boundary, callbacks=_callbacks(part))  # type: ignore[arg-type]
    received = 0
    try:
        async for block in stream:
            received += len(block)
            if received > limit:
                raise HTTPException(
                    413, f"upload larger than the limit of {limit} bytes (POSETRELLIS_MAX_UPLOAD_BYTES)"
                )
            parser.write(block)
            if part.problem:
                raise HTTPException(422, part.problem)
        parser.finalize()
    except MultipartParseError as exc:
        raise HTTPException(422, f"malformed multipart body ({exc})") from None
    finally:
        part.close()
    if part.problem:
        raise HTTPException(422, part.problem)
    if part.path is None or part.in_file:
        raise HTTPException(422, "no complete field 'file' in the upload: send the archive as -F file=@seq.zip")
    return part.path


def _callbacks(part: _FilePart) -> dict[str, object]:
    names = (
        "on_part_begin",
        "on_part_data",
        "on_part_end",
        "on_header_field",
        "on_header_value",
        "on_header_end",
        "on_headers_finished",
    )
    return {n: getattr(part, n) for n in names}
