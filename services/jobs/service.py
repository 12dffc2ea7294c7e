"""Submitting, enqueueing, recovering and reading jobs (used by the CLI and the API)."""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from celery import Celery, group
from sqlalchemy.exc import OperationalError

from services.io.sequence import load_sequence
from services.jobs.queue import DETECT_TASK, TRAJECTORY_TASK
from services.persistence import repositories as repo
from services.persistence.db import dispose_engines, engine_for, transaction
from services.persistence.models import Job, SequenceRecord
from services.persistence.storage import store_sequence
from services.pipeline.config import PipelineConfig, job_chunks
from services.pipeline.result import build_result
from services.settings import Settings

MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["url"] = url
    return cfg


def upgrade_database(url: str) -> None:
    """Bring the database at ``url`` to the newest schema (``alembic upgrade head``)."""
    with engine_for(url).begin() as conn:
        cfg = alembic_config(url)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")


def store(settings: Settings, source: str | Path, user_id: int | None = None) -> int:
    """Validate and store a sequence (content-addressed; storing it again reuses it); returns its id.

    Raises
    ------
    FormatError
        If the sequence is invalid; nothing is stored then.
    """
    stored = store_sequence(source, settings.sequences_dir)
    with transaction(settings.database_url) as s:
        return int(repo.get_or_create_sequence(s, stored, user_id).id)


def create_job(
    settings: Settings,
    sequence_id: int,
    config: PipelineConfig,
    user_id: int | None = None,
    submission_id: int | None = None,
) -> int:
    """A queued job (with its chunks) for a stored sequence; returns the job id.

    Raises
    ------
    ValueError
        If the configuration needs stages that do not exist yet.
    LookupError
        If there is no such sequence.
    """
    config.check_available()
    with transaction(settings.database_url) as s:
        rec = s.get(SequenceRecord, sequence_id)
        if rec is None:
            raise LookupError(f"no sequence {sequence_id}")
        path = rec.storage_path
    seq = load_sequence(path)
    chunks = [(c[0], c[-1]) for c in job_chunks(seq.indices, config)]
    with transaction(settings.database_url) as s:
        rec = s.get(SequenceRecord, sequence_id)
        if rec is None:
            raise LookupError(f"no sequence {sequence_id}")
        job = repo.create_job(
            s,
            rec,
            config.name,
            config.to_dict(),
            chunks,
            seq.n_frames,
            user_id=user_id,
            submission_id=submission_id,
            library_hash=config.library_hash,
        )
        return int(job.id)


def submit(settings: Settings, source: str | Path, config: PipelineConfig, user_id: int | None = None) -> int:
    """Store a sequence and create a queued job for it (:func:`store` then :func:`create_job`)."""
    config.check_available()
    return create_job(settings, store(settings, source, user_id), config, user_id=user_id)


def enqueue(settings: Settings, app: Celery, job_id: int) -> int:
    """Send the per-frame tasks of a job's chunks that are not done; returns how many were sent."""
    with transaction(settings.database_url) as s:
        todo = [c.chunk for c in repo.chunks_of(s, job_id) if c.status in ("pending", "queued")]
        repo.mark_chunks_queued(s, job_id, todo)
    if todo:
        # one group of by-name signatures; no chord: the database, not a result backend, joins the group
        group(app.signature(DETECT_TASK, args=[job_id, chunk]) for chunk in todo).apply_async()
    return len(todo)


def enqueue_trajectory(app: Celery, job_id: int) -> None:
    app.send_task(TRAJECTORY_TASK, args=[job_id])


def reconcile(settings: Settings, app: Celery, stall_seconds: float | None = None) -> dict[str, int]:
    """Send again the work whose messages may have been lost (a broker restart, a worker killed
    while it held unacknowledged messages): chunks queued but not done for ``stall_seconds``, and
    trajectory stages without a heartbeat for as long. Duplicates are harmless (idempotent tasks)."""
    stall = timedelta(seconds=settings.stall_seconds if stall_seconds is None else stall_seconds)
    with transaction(settings.database_url) as s:
        chunks, jobs = repo.stale_work(s, stall)
        by_job: dict[int, list[int]] = {}
        for job_id, chunk in chunks:
            by_job.setdefault(job_id, []).append(chunk)
        for job_id, ids in by_job.items():
            repo.mark_chunks_queued(s, job_id, ids)
        for job_id in jobs:
            repo.touch_trajectory(s, job_id)
    for job_id, chunk in chunks:
        app.send_task(DETECT_TASK, args=[job_id, chunk])
    for job_id in jobs:
        enqueue_trajectory(app, job_id)
    return {"chunks": len(chunks), "trajectories": len(jobs)}


def job_status(settings: Settings, job_id: int) -> dict[str, Any]:
    """Status, stage, progress per stage, timings and error of a job."""
    with transaction(settings.database_url) as s:
        job = repo.get_job(s, job_id)
        if job is None:
            raise LookupError(f"no job {job_id}")
        return describe_job(job)


def describe_job(job: Job) -> dict[str, Any]:
    return {
        "id": job.id,
        "sequence_id": job.sequence_id,
        "submission_id": job.submission_id,
        "config": job.config_name,
        "status": job.status,
        "stage": job.stage,
        "frames_total": job.frames_total,
        "progress": {
            "detect": job.frames_detected / job.frames_total if job.frames_total else 1.0,
            "trajectory": job.frames_tracked / job.frames_total if job.frames_total else 1.0,
        },
        "frames_detected": job.frames_detected,
        "frames_tracked": job.frames_tracked,
        "summary": job.summary,
        "timings": job.timings,
        "error": job.error,
        "created_at": job.created_at.isoformat() if job.created_at else None,
        "finished_at": job.finished_at.isoformat() if job.finished_at else None,
    }


def job_result(settings: Settings, job_id: int) -> dict[str, Any]:
    """The result document of a finished job, read back from the per-frame results."""
    with transaction(settings.database_url) as s:
        job = repo.get_job(s, job_id)
        if job is None:
            raise LookupError(f"no job {job_id}")
        if job.status != "done":
            raise RuntimeError(f"job {job_id} is {job.status}, not done" + (f": {job.error}" if job.error else ""))
        seq = s.get(SequenceRecord, job.sequence_id)
        if seq is None:
            raise LookupError(f"job {job_id}'s sequence {job.sequence_id} is gone")
        rows = [
            {c: getattr(r, c) for c in r.__table__.columns.keys() if c not in ("id", "job_id")}  # noqa: SIM118
            for r in repo.results(s, job_id)
        ]
        obs = repo.observations(s, job_id)
        indices = [o.frame_index for o in obs]
        compute = sum(o.seconds for o in obs) + sum(r["seconds"] for r in rows)
        sequence = {
            "id": seq.id,
            "name": seq.name,
            "content_hash": seq.content_hash,
            "cameras": seq.cameras,
            "frames": seq.frame_count,
            "fps": seq.fps,
        }
        info = describe_job(job)
        return build_result(rows, indices, dict(job.config), sequence, compute, job=info)


def wait(
    settings: Settings,
    app: Celery,
    job_id: int,
    progress: Callable[[dict[str, Any]], None] | None = None,
    poll: float = 0.5,
    timeout: float | None = None,
) -> dict[str, Any]:
    """Wait for a job to finish, re-sending lost work as :func:`reconcile` does; returns the final status.

    Database errors while polling (a restart) are waited out.
    """
    start = time.monotonic()
    last_reconcile = start
    while True:
        try:
            status = job_status(settings, job_id)
        except OperationalError:
            dispose_engines()
            time.sleep(poll)
            continue
        if progress is not None:
            progress(status)
        if status["status"] in ("done", "failed"):
            return status
        now = time.monotonic()
        if now - last_reconcile > max(1.0, settings.stall_seconds / 4):
            try:
                reconcile(settings, app)
            except OperationalError:
                dispose_engines()
            last_reconcile = now
        if timeout is not None and now - start > timeout:
            raise TimeoutError(f"job {job_id} not finished after {timeout:g} s (status {status['status']})")
        time.sleep(poll)
