"""Celery tasks: thin wrappers that take ids, call one runner in services.jobs, and enqueue the next step.

The library tasks take a shard folder on shared storage and an index (the build's parameters are in the folder),
and write one file each (:mod:`services.jobs.library`)."""

from __future__ import annotations

from typing import Any

from celery import Celery, Task
from kombu.exceptions import OperationalError as KombuOperationalError
from redis.exceptions import ConnectionError as RedisConnectionError
from sqlalchemy.exc import InterfaceError, OperationalError

from services.jobs import library, recovery, runners, submit
from services.jobs.queue import (
    DETECT_TASK,
    FRAMES_QUEUE,
    LIBRARY_GROUP_TASK,
    LIBRARY_MERGE_TASK,
    LIBRARY_SHARD_TASK,
    RECONCILE_TASK,
    TRAJECTORY_TASK,
)
from services.persistence.db import dispose_engines, transaction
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
    """Stage 1 of one chunk; then the trajectory stage goes on with the frames done so far (sent by the task
    that completes the last chunk, and by each whose earlier chunks are all done)."""
    if runners.run_detect(get_settings(), job_id, chunk, self.request.hostname, self.request.id):
        submit.enqueue_trajectory(app, job_id)
    return job_id


def consumes_frames(celery_app: Celery) -> bool:
    """Whether this worker takes stage-1 work: it consumes the frames queue (``--queues``; a worker whose
    queues are not selected consumes every queue)."""
    queues = celery_app.amqp.queues.consume_from
    return not queues or FRAMES_QUEUE in queues


@app.task(name=TRAJECTORY_TASK, bind=True, **_RETRY)
def trajectory(self: Task, job_id: int) -> int:
    """Stage 2 of a job, in frame order, on the trajectory queue; on a worker that takes no stage-1 work it
    follows the running chunks' frames however many chunks still wait (``dedicated``)."""
    runners.run_trajectory(
        get_settings(), job_id, self.request.hostname, self.request.id, dedicated=not consumes_frames(self.app)
    )
    return job_id


@app.task(name=RECONCILE_TASK, acks_late=False, ignore_result=True)
def reconcile() -> dict[str, int]:
    """Periodic (beat): send again work that dead workers held or whose messages were lost (every worker
    also does this on its heartbeat, :mod:`workers.app`; beat is for deployments that want it anyway)."""
    settings = get_settings()
    with transaction(settings.database_url) as session:
        return recovery.reconcile(session, app, settings.stall_seconds, settings.worker_dead_seconds)


class LibraryTask(Task):
    """Leaves the reason in the shard folder when a library unit fails for good (the client reports it)."""

    def on_failure(self, exc: BaseException, task_id: str, args: Any, kwargs: Any, einfo: Any) -> None:
        kind = {LIBRARY_SHARD_TASK: "shard", LIBRARY_GROUP_TASK: "group"}.get(self.name, "merge")
        index = int(args[1]) if kind != "merge" else 0
        library.record_failure(str(args[0]), kind, index, f"{type(exc).__name__}: {exc}")


# idempotent (each writes one file atomically and skips it when present): late acknowledgement is safe
_LIBRARY = {"acks_late": True, "base": LibraryTask, "ignore_result": True}


@app.task(name=LIBRARY_SHARD_TASK, **_LIBRARY)
def library_shard(folder: str, index: int) -> int:
    """Build one shard of an exemplar library into the shard folder (skipped when there)."""
    return library.run_shard(folder, index)


@app.task(name=LIBRARY_GROUP_TASK, **_LIBRARY)
def library_merge_group(folder: str, index: int) -> int:
    """Merge one group of the tree merge (its inputs are in the shard folder; skipped when done)."""
    return library.run_merge_group(folder, index)


@app.task(name=LIBRARY_MERGE_TASK, **_LIBRARY)
def library_merge(folder: str, out: str, request: str, build: dict[str, Any], keep_shards: bool) -> str:
    """The final merge of a library build, once every shard and group is there: writes the library."""
    return library.run_merge(folder, out, request, build, keep_shards)
