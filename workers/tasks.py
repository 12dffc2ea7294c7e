"""Celery tasks: thin wrappers that take ids, call one runner in services.jobs, and enqueue the next step."""

from __future__ import annotations

from typing import Any

from celery import Task
from kombu.exceptions import OperationalError as KombuOperationalError
from redis.exceptions import ConnectionError as RedisConnectionError
from sqlalchemy.exc import InterfaceError, OperationalError

from services.jobs import runners, service
from services.jobs.queue import DETECT_TASK, RECONCILE_TASK, TRAJECTORY_TASK
from services.persistence.db import dispose_engines
from services.settings import get_settings
from workers.app import app

TRANSIENT: tuple[type[BaseException], ...] = (
    OperationalError,
    InterfaceError,
    KombuOperationalError,
    RedisConnectionError,
    ConnectionError,
)
"""Errors that a retry can cure: the database or broker restarting, a dropped connection."""


class JobTask(Task):
    """Marks the job failed, with the reason, when the task fails for good."""

    def on_failure(self, exc: BaseException, task_id: str, args: Any, kwargs: Any, einfo: Any) -> None:
        job_id = int(args[0])
        what = f"chunk {args[1]}" if self.name == DETECT_TASK else "trajectory"
        reason = str(exc) if isinstance(exc, runners.JobFailed) else f"{type(exc).__name__}: {exc}"
        try:
            runners.fail(get_settings(), job_id, f"{what}: {reason}")
        except TRANSIENT:
            dispose_engines()

    def before_start(self, task_id: str, args: Any, kwargs: Any) -> None:
        if self.request.retries:
            dispose_engines()


_RETRY = {
    "autoretry_for": TRANSIENT,
    "retry_backoff": 1,
    "retry_backoff_max": 20,
    "retry_jitter": False,
    "max_retries": get_settings().task_retries,
    "acks_late": True,
    "base": JobTask,
}


@app.task(name=DETECT_TASK, bind=True, **_RETRY)
def detect_chunk(self: Task, job_id: int, chunk: int) -> int:
    """Stage 1 of one chunk; the task that completes the last chunk enqueues the trajectory stage."""
    if runners.run_detect(get_settings(), job_id, chunk):
        service.enqueue_trajectory(app, job_id)
    return job_id


@app.task(name=TRAJECTORY_TASK, bind=True, **_RETRY)
def trajectory(self: Task, job_id: int) -> int:
    """Stage 2 of a job, in frame order, on the trajectory queue."""
    runners.run_trajectory(get_settings(), job_id)
    return job_id


@app.task(name=RECONCILE_TASK, acks_late=False, ignore_result=True)
def reconcile() -> dict[str, int]:
    """Periodic (beat): send again work whose messages were lost."""
    return service.reconcile(get_settings(), app)
