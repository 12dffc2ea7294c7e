"""``posetrellis bench dashboard``: how long the dashboard's job page takes to load in a real browser.

The job is synthetic but stored as a worker stores one: a sequence of ``frames`` frames (the default rig at
half size, a textured background per camera) with per-frame answers (poses of a walking person, errors,
some frames missed) and its summary, marked succeeded. The server is ``posetrellis serve`` in a subprocess
(:func:`services.bench.api.served`), the browser Debian's ``chromium`` driven by Playwright (the ``dev``
extra), signed in with a fresh token. Each load opens ``/#/jobs/ID`` in a new browser context (an empty
cache, as on a first visit) and reads the page's performance marks: ``job-ready`` (status, summary, plot
and 3D view drawn) and ``overlay-ready`` (the first overlay image shown), in ms from the start of
navigation. The first load meets a fresh server (its first overlay compiles or loads the renderer's
kernels); the median is over the others.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from services.bench.api import served
from services.bench.report import BenchReport
from services.body.model import N_DOF, POSE_INDEX, forward_kinematics
from services.geometry.camera import Rig
from services.geometry.rigs import default_rig
from services.io.calibration import write_calibration
from services.io.sequence import write_image
from services.jobs import submit
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.schema import upgrade_database
from services.persistence.storage import store_sequence
from services.pipeline.config import job_config
from services.pipeline.records import FrameEvaluation, PersonAnswer, Pose3D
from services.pipeline.result import summary_of
from services.settings import Settings

CHROMIUM = "/usr/bin/chromium"


def plain_sequence(folder: Path, frames: int, seed: int = 0, scale: float = 0.5) -> Path:
    """A valid sequence of ``frames`` frames per camera of the default rig scaled by ``scale``: the same
    textured background in every frame (cheap to write, store and read)."""
    base = default_rig()
    rig = Rig(cameras=tuple(c.rescaled(scale) for c in base.cameras), fps=base.fps)
    rng = np.random.default_rng(seed)
    write_calibration(rig, folder / "calibration.json")
    for cam in rig.cameras:
        tiles = rng.integers(40, 200, size=(cam.height // 16 + 1, cam.width // 16 + 1, 3)).astype(np.uint8)
        image = np.kron(tiles, np.ones((16, 16, 1), np.uint8))[: cam.height, : cam.width]
        first = folder / "frames" / cam.name / f"{0:06d}.png"
        write_image(first, image)
        for i in range(1, frames):
            shutil.copyfile(first, first.with_name(f"{i:06d}.png"))
    return folder


def synthetic_answers(
    frames: int, miss_every: int = 50, seed: int = 0
) -> tuple[list[PersonAnswer], list[FrameEvaluation]]:
    """One person walking across the floor for ``frames`` frames, answered in every frame but each
    ``miss_every``-th (missed there), with on-line errors around 8 cm and smoothed ones a little lower."""
    rng = np.random.default_rng(seed)
    answers, evaluations = [], []
    for i in range(frames):
        if miss_every and i % miss_every == miss_every - 1:
            evaluations.append(FrameEvaluation(i, truth=1, answered=0, false_answers=0))
            continue
        pose = np.zeros(N_DOF)
        pose[POSE_INDEX["torso_phi"]] = 0.02 * i
        pose[POSE_INDEX["l_shoulder_phi"]] = 0.5 + 0.4 * np.sin(0.1 * i)
        pose[POSE_INDEX["r_shoulder_theta"]] = 0.6 + 0.5 * np.cos(0.08 * i)
        pose[POSE_INDEX["r_elbow_theta"]] = 0.8
        root = np.array([-1.5 + 3.0 * i / max(frames - 1, 1), 0.4 * np.sin(0.02 * i), 1.15])
        joints = forward_kinematics(pose, root)[0]
        error = float(8.0 + 3.0 * np.sin(0.05 * i) + rng.normal(0, 1.5))
        online = Pose3D(root=root, angles=pose, joints=joints, error_cm=error)
        smoothed = Pose3D(root=root, angles=pose, joints=joints, error_cm=0.8 * error)
        answers.append(
            PersonAnswer(
                i, 0, online, smoothed, root_error_cm=3.0, log_likelihood=-14.0, candidate_count=400, seconds=0.01
            )
        )
        evaluations.append(FrameEvaluation(i, truth=1, answered=1, false_answers=0))
    return answers, evaluations


def synthetic_job(session: Session, settings: Settings, user_id: int, frames: int, seed: int = 0) -> int:
    """Store :func:`plain_sequence` and a succeeded job on it with :func:`synthetic_answers`, as a worker
    leaves one (answers, evaluations, summary, progress); returns the job's id."""
    work = Path(tempfile.mkdtemp(prefix="bench-dashboard-"))
    try:
        stored = store_sequence(plain_sequence(work / f"plain{frames}", frames, seed), settings.sequences_dir)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rec = submit.record_sequence(session, stored, user_id)
    job = submit.create_job(session, rec.id, job_config("single", {}, seed=seed), user_id=user_id)
    answers, evaluations = synthetic_answers(frames, seed=seed)
    repo.upsert_answers(session, job.id, answers)
    repo.upsert_evaluations(session, job.id, evaluations)
    summary = summary_of(answers, evaluations, frames, sum(a.seconds for a in answers))
    job.frames_detected = job.frames_tracked = frames
    session.flush()
    repo.finish_job(session, job.id, summary, {"wall_seconds": 1.0})
    return int(job.id)


def _load_times(base: str, token: str, job_id: int, loads: int) -> list[dict[str, float]]:
    from playwright.sync_api import sync_playwright

    script = f"sessionStorage.setItem('posetrellis.token', {token!r});"
    marks = """() => Object.fromEntries(performance.getEntriesByType('mark')
        .filter(m => m.name.startsWith('posetrellis:')).map(m => [m.name.slice(12), m.startTime]))"""
    out = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM)
        try:
            for _ in range(loads):
                # a new context each time: an empty cache, as on a first visit
                context = browser.new_context()
                context.add_init_script(script)
                page = context.new_page()
                page.goto(f"{base}/#/jobs/{job_id}")
                page.wait_for_function(
                    "() => performance.getEntriesByName('posetrellis:overlay-ready').length > 0", timeout=120_000
                )
                out.append(page.evaluate(marks))
                context.close()
        finally:
            browser.close()
    return out


def bench_dashboard(settings: Settings, frames: int = 600, loads: int = 6, seed: int = 0) -> BenchReport:
    """Serve the API on loopback, store a synthetic ``frames``-frame job and time its page (module docstring).

    Raises
    ------
    ValueError
        On fewer than 2 frames or loads.
    RuntimeError
        If Playwright or chromium is missing, or the server does not start.
    """
    if frames < 2 or loads < 2:
        raise ValueError(f"frames and loads must be at least 2, got {frames} and {loads}")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        raise RuntimeError("bench dashboard needs Playwright: pip install -e '.[dev]'") from None
    if not Path(CHROMIUM).exists():
        raise RuntimeError(f"bench dashboard needs Debian's chromium at {CHROMIUM}: apt-get install chromium")
    import httpx2 as httpx

    settings.ensure_home()
    upgrade_database(settings.database_url)
    with transaction(settings.database_url) as s:
        user, token = repo.create_user(s, f"bench-{os.getpid()}-{time.time_ns()}")
        t0 = time.perf_counter()
        job_id = synthetic_job(s, settings, user.id, frames, seed)
        setup_s = time.perf_counter() - t0
    with served(settings) as base:
        auth = {"Authorization": f"Bearer {token}"}
        sizes = {
            name: len(httpx.get(f"{base}/v1/jobs/{job_id}/{name}", headers=auth, timeout=60).content)
            for name in ("frames", "result")
        }
        times = _load_times(base, token, job_id, loads)
    ready = [t["job-ready"] for t in times]
    overlay = [t["overlay-ready"] for t in times]
    warm_ready, warm_overlay = statistics.median(ready[1:]), statistics.median(overlay[1:])
    doc: dict[str, Any] = {
        "database": settings.database_url.split("://", 1)[0],
        "frames": frames,
        "loads": loads,
        "setup_seconds": setup_s,
        "frames_bytes": sizes["frames"],
        "result_bytes": sizes["result"],
        "job_ready_ms": ready,
        "overlay_ready_ms": overlay,
        "median_job_ready_ms": warm_ready,
        "median_overlay_ready_ms": warm_overlay,
    }
    lines = (
        f"dashboard job page, {frames}-frame job ({doc['database']} database), {loads} loads in chromium:",
        f"  summary, plot and 3D view drawn: {warm_ready:.0f} ms median (first load {ready[0]:.0f} ms)",
        f"  first overlay image shown:       {warm_overlay:.0f} ms median (first load {overlay[0]:.0f} ms)",
        f"  GET /v1/jobs/{{id}}/frames: {sizes['frames'] / 1e3:.0f} kB (the result document: "
        f"{sizes['result'] / 1e3:.0f} kB)",
    )
    return BenchReport(lines=lines, document=doc)
