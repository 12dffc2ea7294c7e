"""Recovering lost work: messages a broker restart or a dead worker took with it are sent again."""

from __future__ import annotations

from datetime import timedelta

from celery import Celery
from sqlalchemy.orm import Session

from services.jobs.queue import DETECT_TASK
from services.jobs.submit import enqueue_trajectory
from services.persistence import repositories as repo
from services.persistence.db import after_commit


def reconcile(session: Session, app: Celery, stall_seconds: float) -> dict[str, int]:
    """Send again the work whose messages may have been lost: chunks queued but not done for
    ``stall_seconds``, and trajectory stages without a heartbeat for as long (after the caller's
    transaction commits). Duplicates are harmless (idempotent tasks)."""
    chunks, jobs = repo.stale_work(session, timedelta(seconds=stall_seconds))
    by_job: dict[int, list[int]] = {}
    for job_id, chunk in chunks:
        by_job.setdefault(job_id, []).append(chunk)
    for job_id, ids in by_job.items():
        repo.mark_chunks_queued(session, job_id, ids)
    for job_id in jobs:
        repo.touch_trajectory(session, job_id)

    def send() -> None:
        for job_id, chunk in chunks:
            app.send_task(DETECT_TASK, args=[job_id, chunk])
        for job_id in jobs:
            enqueue_trajectory(app, job_id)

    after_commit(session, send)
    return {"chunks": len(chunks), "trajectories": len(jobs)}
