"""``posetrellis bench api``: the HTTP API under a bounded loopback load, and the upload throughput.

The server is ``posetrellis serve`` in a subprocess on 127.0.0.1 (this module never imports the API),
on the configured database and broker. Figures: requests per second and p50 / p99 latency of
``GET /v1/jobs/{id}`` from ``concurrency`` clients sending ``requests`` requests in all (after a
warm-up), and the wall time and MB/s of uploading one sequence of about ``upload_mb`` MB of noise
frames (incompressible PNGs in a stored zip), which includes streaming it to storage, decoding every
frame and recording it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from services.bench.report import BenchReport
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from services.io.sequence import write_image
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.schema import upgrade_database
from services.settings import Settings


def noise_sequence(folder: Path, frames: int, seed: int = 0) -> Path:
    """A valid sequence of ``frames`` noise frames per camera of the default rig (PNG, about 0.9 MB each)."""
    rig = default_rig()
    rng = np.random.default_rng(seed)
    write_calibration(rig, folder / "calibration.json")
    for cam in rig.cameras:
        for i in range(frames):
            img = rng.integers(0, 256, size=(cam.height, cam.width, 3), dtype=np.uint8)
            write_image(folder / "frames" / cam.name / f"{i:06d}.png", img)
    return folder


def zip_stored(folder: Path, out: Path) -> Path:
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(folder).as_posix())
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _environment(settings: Settings) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        POSETRELLIS_HOME=str(settings.home),
        POSETRELLIS_DATABASE_URL=settings.database_url,
        POSETRELLIS_BROKER_URL=settings.broker_url,
    )
    return env


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


async def _load(
    base: str, path: str, headers: dict[str, str], requests: int, concurrency: int
) -> tuple[float, list[float]]:
    import httpx2 as httpx

    latencies: list[float] = []
    remaining = requests
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=base, headers=headers, limits=limits, timeout=30) as client:

        async def one_client() -> None:
            nonlocal remaining
            while remaining > 0:
                remaining -= 1
                t0 = time.perf_counter()
                r = await client.get(path)
                latencies.append(time.perf_counter() - t0)
                if r.status_code != 200:
                    raise RuntimeError(f"GET {path} answered {r.status_code}: {r.text[:200]}")

        start = time.perf_counter()
        await asyncio.gather(*(one_client() for _ in range(concurrency)))
        wall = time.perf_counter() - start
    return wall, latencies


@contextlib.contextmanager
def served(settings: Settings, log: Path | None = None, timeout: float = 60.0) -> Iterator[str]:
    """``posetrellis serve`` in a subprocess on a free loopback port, on ``settings``' home, database and
    broker, for the duration of a ``with`` block; yields its base URL (``http://127.0.0.1:PORT``).

    Its output goes to ``log`` (appended) when given.

    Raises
    ------
    RuntimeError
        If the server exits, or does not answer ``GET /v1/health`` within ``timeout`` seconds.
    """
    import httpx2 as httpx

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "services.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(log.open("ab")) if log is not None else subprocess.DEVNULL
        server = subprocess.Popen(
            cmd, env=_environment(settings), stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            deadline = time.monotonic() + timeout
            while True:
                try:
                    if httpx.get(f"{base}/v1/health", timeout=2).status_code in (200, 503):
                        break
                except httpx.TransportError:
                    pass
                if server.poll() is not None:
                    raise RuntimeError(f"posetrellis serve exited with {server.returncode}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"posetrellis serve did not answer in {timeout:.0f} s")
                time.sleep(0.1)
            yield base
        finally:
            server.terminate()
            try:
                server.wait(20)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()


def bench_api(
    settings: Settings, requests: int = 2000, concurrency: int = 8, upload_mb: float = 100.0, warmup: int = 100
) -> BenchReport:
    """Serve the API on loopback and measure ``GET /v1/jobs/{id}`` and one upload (see the module docstring).

    Raises
    ------
    ValueError
        On non-positive counts.
    RuntimeError
        If the server does not start or a request fails.
    """
    if requests < 1 or concurrency < 1 or not upload_mb > 0:
        raise ValueError("requests, concurrency and upload_mb must be positive")
    import httpx2 as httpx

    settings.ensure_home()
    upgrade_database(settings.database_url)
    with transaction(settings.database_url) as s:
        _, token = repo.create_user(s, f"bench-{os.getpid()}-{time.time_ns()}")
    auth = {"Authorization": f"Bearer {token}"}
    work = Path(tempfile.mkdtemp(prefix="bench-api-"))
    try:
        with served(settings) as base:
            small = zip_stored(noise_sequence(work / "small", 2, seed=1), work / "small.zip")
            with httpx.Client(base_url=base, headers=auth, timeout=600) as client, small.open("rb") as fh:
                r = client.post("/v1/sequences", files={"file": ("small.zip", fh, "application/zip")})
                if r.status_code != 201:
                    raise RuntimeError(f"upload answered {r.status_code}: {r.text[:300]}")
                r = client.post("/v1/jobs", json={"sequence_id": r.json()["id"], "config": "track-only"})
                if r.status_code != 202:
                    raise RuntimeError(f"POST /v1/jobs answered {r.status_code}: {r.text[:300]}")
                job_id = int(r.json()["id"])
            path = f"/v1/jobs/{job_id}"
            asyncio.run(_load(base, path, auth, warmup, concurrency))
            wall, latencies = asyncio.run(_load(base, path, auth, requests, concurrency))

            cams = len(default_rig().cameras)
            frames = max(1, math.ceil(upload_mb * 1e6 / (cams * 0.93e6)))
            big = zip_stored(noise_sequence(work / "big", frames, seed=2), work / "big.zip")
            size = big.stat().st_size
            with httpx.Client(base_url=base, headers=auth, timeout=3600) as client, big.open("rb") as fh:
                t0 = time.perf_counter()
                r = client.post("/v1/sequences", files={"file": ("big.zip", fh, "application/zip")})
                upload_s = time.perf_counter() - t0
            if r.status_code != 201:
                raise RuntimeError(f"upload answered {r.status_code}: {r.text[:300]}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rps = requests / wall
    p50, p99 = 1000 * _percentile(latencies, 50), 1000 * _percentile(latencies, 99)
    mb = size / 1e6
    doc = {
        "database": settings.database_url.split("://", 1)[0],
        "broker": settings.broker_url.split("://", 1)[0],
        "requests": requests,
        "concurrency": concurrency,
        "rps": rps,
        "p50_ms": p50,
        "p99_ms": p99,
        "upload_bytes": size,
        "upload_frames": frames * cams,
        "upload_seconds": upload_s,
        "upload_mb_per_s": mb / upload_s,
    }
    lines = (
        f"GET /v1/jobs/{{id}}: {requests} requests from {concurrency} loopback clients: {rps:.0f} requests/s, "
        f"p50 {p50:.1f} ms, p99 {p99:.1f} ms ({doc['database']} database, {doc['broker']} broker)",
        f"POST /v1/sequences: {mb:.0f} MB ({frames * cams} noise PNG frames, stored zip) in {upload_s:.1f} s: "
        f"{mb / upload_s:.1f} MB/s (streamed to storage, every frame decoded, recorded)",
    )
    return BenchReport(lines=lines, document=doc)
