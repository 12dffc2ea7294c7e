"""Bad uploads are refused before they are accepted: 4xx with a detail naming the file and the problem, and
nothing of them left in storage or the database (httpx against the app on the real PostgreSQL)."""

from __future__ import annotations

import asyncio
import io
import shutil
import socket
import stat
import tarfile
import threading
import time
import zipfile
from collections.abc import AsyncIterator
from pathlib import Path

import cv2
import httpx2 as httpx
import pytest
from sqlalchemy import func, select

from api.app import create_app
from services.persistence.db import transaction
from services.persistence.models import SequenceRecord
from services.settings import Settings
from tests.api.conftest import zipped

pytestmark = pytest.mark.integration


def sequence_count(settings: Settings) -> int:
    with transaction(settings.database_url) as s:
        return int(s.scalar(select(func.count()).select_from(SequenceRecord)) or 0)


def leftovers(settings: Settings) -> list[str]:
    return sorted(p.name for p in settings.sequences_dir.iterdir() if p.name.startswith("."))


def refused(api, auth, settings, data: bytes, name: str = "bad.zip", status: int = 422) -> str:
    before = sequence_count(settings), sorted(p.name for p in settings.sequences_dir.iterdir())
    r = api.post("/v1/sequences", headers=auth, files={"file": (name, data, "application/octet-stream")})
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert str(settings.home) not in detail and "/tmp" not in detail, detail
    assert (sequence_count(settings), sorted(p.name for p in settings.sequences_dir.iterdir())) == before
    return str(detail)


def with_limits(settings: Settings, **limits: object):
    from fastapi.testclient import TestClient

    return TestClient(create_app(settings.model_copy(update=limits)), raise_server_exceptions=False)


def scene_copy(scene_dir: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(scene_dir, tmp_path / "scene"))


# -- archives -------------------------------------------------------------------------------------------
def test_a_zip_bomb_is_cut_off_while_extracting(api, ada, pg_settings, scene_zip):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        with zipfile.ZipFile(io.BytesIO(scene_zip)) as src:
            for info in src.infolist():
                zf.writestr(info.filename, src.read(info))
        zf.writestr("padding.bin", bytes(64 * 1024**2))
    assert len(buf.getvalue()) < 2 * 1024**2
    detail = refused(api, ada, pg_settings, buf.getvalue())
    assert "bad.zip" in detail and "padding.bin" in detail and "archive bomb" in detail


def test_too_many_members_or_bytes_are_refused(ada, pg_settings, scene_zip):
    with with_limits(pg_settings, archive_max_members=5) as c:
        detail = refused(c, ada, pg_settings, scene_zip)
        assert "more than 5 members" in detail
    with with_limits(pg_settings, archive_max_bytes=20_000) as c:
        detail = refused(c, ada, pg_settings, scene_zip)
        assert "more than 20000 bytes uncompressed" in detail


@pytest.mark.parametrize(("kind", "words"), [(stat.S_IFLNK, "symbolic link"), (stat.S_IFCHR, "device")])
def test_zip_links_and_devices_are_refused(api, ada, pg_settings, scene_zip, kind, words):
    buf = io.BytesIO(scene_zip)
    with zipfile.ZipFile(buf, "a") as zf:
        info = zipfile.ZipInfo("frames/cam0/link.png")
        info.external_attr = (kind | 0o777) << 16
        zf.writestr(info, "/etc/passwd")
    detail = refused(api, ada, pg_settings, buf.getvalue())
    assert "frames/cam0/link.png" in detail and words in detail


def test_tar_links_and_traversal_are_refused(api, ada, pg_settings, scene_dir, tmp_path):
    for member in (tarfile.TarInfo("frames/cam0/x.png"), tarfile.TarInfo("../evil.txt")):
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tf:
            tf.add(scene_dir, arcname=".")
            if member.name.startswith(".."):
                member.size = 1
                tf.addfile(member, io.BytesIO(b"x"))
            else:
                member.type, member.linkname = tarfile.SYMTYPE, "/etc/passwd"
                tf.addfile(member)
        detail = refused(api, ada, pg_settings, buf.getvalue(), "bad.tar.gz")
        assert member.name in detail


def test_a_body_that_is_no_archive_is_refused(api, ada, pg_settings):
    assert "not a valid zip" in refused(api, ada, pg_settings, b"not a zip")
    assert ".zip or .tar.gz" in refused(api, ada, pg_settings, b"abc", "x.rar")


# -- frames ---------------------------------------------------------------------------------------------
def test_a_corrupt_later_frame_is_refused(api, ada, pg_settings, scene_dir, tmp_path):
    seq = scene_copy(scene_dir, tmp_path)
    (seq / "frames" / "cam1" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage IEND\xaeB`\x82")
    detail = refused(api, ada, pg_settings, zipped(seq))
    assert detail.startswith("frames/cam1/000002.png: not a readable image"), detail


def test_truncated_png_and_jpeg_frames_are_refused(api, ada, pg_settings, scene_dir, tmp_path):
    seq = scene_copy(scene_dir, tmp_path)
    png = seq / "frames" / "cam2" / "000001.png"
    png.write_bytes(png.read_bytes()[:-200])
    assert "frames/cam2/000001.png: truncated PNG" in refused(api, ada, pg_settings, zipped(seq))
    seq = scene_copy(scene_dir, tmp_path / "j")
    frame = seq / "frames" / "cam0" / "000001.png"
    ok, jpg = cv2.imencode(".jpg", cv2.imread(str(frame)))
    assert ok
    frame.unlink()
    (seq / "frames" / "cam0" / "000001.jpg").write_bytes(jpg.tobytes()[: len(jpg) // 2])
    assert "frames/cam0/000001.jpg: truncated JPEG" in refused(api, ada, pg_settings, zipped(seq))


def test_videos_must_decode_to_the_same_frame_count(api, ada, pg_settings, scene_dir, tmp_path):
    seq = scene_copy(scene_dir, tmp_path)
    frames = seq / "frames"
    (seq / "videos").mkdir()
    for k, cam in enumerate(sorted(p.name for p in frames.iterdir())):
        images = [cv2.imread(str(p)) for p in sorted((frames / cam).iterdir())]
        h, w = images[0].shape[:2]
        out = cv2.VideoWriter(str(seq / "videos" / f"{cam}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 20, (w, h))
        for img in images[: len(images) - (k == 1)]:
            out.write(img)
        out.release()
    shutil.rmtree(frames)
    shutil.rmtree(seq / "masks", ignore_errors=True)
    (seq / "groundtruth.json").unlink()
    detail = refused(api, ada, pg_settings, zipped(seq))
    assert "videos/cam1.avi: 2 frames, but cam0.avi has 3" in detail, detail


# -- the request itself ---------------------------------------------------------------------------------
class Body:
    """A streamed request body that counts how much of it the server pulled."""

    def __init__(self, blocks: int, size: int = 1 << 20) -> None:
        self.blocks, self.size, self.sent = blocks, size, 0

    async def __aiter__(self) -> AsyncIterator[bytes]:
        head = b'--b\r\nContent-Disposition: form-data; name="file"; filename="big.zip"\r\n\r\n'
        yield head
        for _ in range(self.blocks):
            self.sent += 1
            yield bytes(self.size)


def post_stream(settings: Settings, body: Body, headers: dict[str, str]) -> httpx.Response:
    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=create_app(settings))
        async with httpx.AsyncClient(transport=transport, base_url="http://api") as client:
            return await client.post(
                "/v1/sequences",
                content=body,
                headers={"Content-Type": "multipart/form-data; boundary=b", **headers},
            )

    return asyncio.run(go())


def test_authentication_comes_before_the_body_is_read(pg_settings):
    body = Body(100)
    r = post_stream(pg_settings, body, {})
    assert r.status_code == 401 and "Authorization: Bearer" in r.json()["detail"]
    assert body.sent <= 1


def test_a_body_past_the_limit_is_cut_off_with_413(pg_settings, ada):
    body = Body(100)
    r = post_stream(pg_settings.model_copy(update={"max_upload_bytes": 5 * 1024**2}), body, ada)
    assert r.status_code == 413 and "limit of 5242880 bytes" in r.json()["detail"]
    assert body.sent <= 7
    assert leftovers(pg_settings) == []


def test_a_declared_length_over_the_limit_is_answered_at_once(pg_settings, ada):
    """On a real socket: the headers alone get the 413, and the connection is closed."""
    import uvicorn

    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(pg_settings), host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        for _ in range(100):
            if server.started:
                break
            time.sleep(0.05)
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            sock.sendall(
                b"POST /v1/sequences HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                + f"Authorization: {ada['Authorization']}\r\nContent-Length: 9000000000\r\n\r\n".encode()
            )
            answer = b""
            while chunk := sock.recv(65536):
                answer += chunk
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        assert b"larger than the limit" in answer
    finally:
        server.should_exit = True
        thread.join(10)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unknown_form_fields_are_refused(api, ada, pg_settings, scene_zip):
    r = api.post(
        "/v1/sequences",
        headers=ada,
        files={"file": ("s.zip", scene_zip, "application/zip")},
        data={"extra": "1"},
    )
    assert r.status_code == 422 and "unknown form field 'extra'" in r.json()["detail"]
    r = api.post("/v1/sequences", headers=ada, json={"file": "x"})
    assert r.status_code == 422 and "multipart/form-data" in r.json()["detail"]
    assert leftovers(pg_settings) == []
