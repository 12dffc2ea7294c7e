"""Recovering lost work: what a dead worker held, and messages a broker restart took with it, are sent again.

Lost work is found from the workers' liveness (:func:`services.persistence.repositories.heartbeat`, written
by every worker every few seconds), not from how long a chunk runs: a chunk held by a live worker is never
sent again, so it is never computed twice at once, and one held by a worker killed whole is sent again as
soon as the worker has been silent for ``worker_dead_seconds``, long before the broker would redeliver
its unacknowledged message (Redis's visibility timeout). A late redelivery of that message is harmless:
the chunk is done (skipped) or held by the new delivery (skipped).
"""

from __future__ import annotations

from datetime import timedelta

from celery import Celery
from sqlalchemy.orm import Session

from services.jobs.queue import DETECT_TASK
from services.jobs.submit import enqueue_trajectory
from services.persistence import repositories as repo
from services.persistence.db import after_commit

FORGET_WORKERS_AFTER = timedelta(days=1)
"""Rows of workers silent this long are removed (they were killed and never said goodbye)."""


def reconcile(session: Session, app: Celery, stall_seconds: float, dead_seconds: float = 15.0) -> dict[str, int]:
    """Take the lost work (:func:`services.persistence.repositories.take_lost_work`: held by a worker
    silent for ``dead_seconds``, or queued and started by nobody for ``stall_seconds``) and send it again
    once the caller's transaction commits. Safe to run from every worker at once: each piece of lost work
    is taken by one transaction, and duplicates are harmless anyway (idempotent tasks)."""
    chunks, jobs = repo.take_lost_work(session, timedelta(seconds=stall_seconds), timedelta(seconds=dead_seconds))
    repo.forget_silent_workers(session, FORGET_WORKERS_AFTER)

    def send() -> None:
        for job_id, chunk in chunks:
            app.send_task(DETECT_TASK, args=[job_id, chunk])
        for job_id in jobs:
            enqueue_trajectory(app, job_id)

    if chunks or jobs:
        after_commit(session, send)
    return {"chunks": len(chunks), "trajectories": len(jobs)}
