"""The Celery configuration shared by the workers and the clients that enqueue tasks by name."""

from __future__ import annotations

import os
import socket
import uuid
from typing import Any

from celery import Celery

from services.settings import Settings

DETECT_TASK = "posetrellis.detect_chunk"
TRAJECTORY_TASK = "posetrellis.trajectory"
RECONCILE_TASK = "posetrellis.reconcile"
LIBRARY_SHARD_TASK = "posetrellis.library_shard"
LIBRARY_GROUP_TASK = "posetrellis.library_merge_group"
LIBRARY_MERGE_TASK = "posetrellis.library_merge"

FRAMES_QUEUE = "frames"
TRAJECTORY_QUEUE = "trajectory"
LIBRARY_QUEUE = "library"
"""Exemplar library builds (``posetrellis library build --distributed``); ``posetrellis worker --queues library``."""
QUEUES = (FRAMES_QUEUE, TRAJECTORY_QUEUE, LIBRARY_QUEUE)


def celery_config(settings: Settings) -> dict[str, Any]:
    """Celery settings: late acknowledgement (tasks are idempotent), one message at a time per process,
    no result backend (state lives in the database), routes by queue."""
    options: dict[str, Any] = {}
    if settings.broker_url.startswith("redis"):
        # unacknowledged messages of a worker that died come back after this long; the workers' liveness
        # (services.jobs.recovery) re-sends what a dead worker held much sooner
        options["visibility_timeout"] = max(60, int(settings.stall_seconds * 4))
    if settings.broker_url.startswith("sqla+sqlite"):
        # passed to SQLAlchemy's create_engine by kombu: wait for SQLite's write lock instead of failing
        options["connect_args"] = {"timeout": 30}
    return {
        "broker_url": settings.broker_url,
        "broker_connection_retry_on_startup": True,
        "broker_connection_max_retries": None,
        "broker_transport_options": options,
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "task_acks_on_failure_or_timeout": True,
        "worker_prefetch_multiplier": 1,
        "task_ignore_result": True,
        "result_backend": None,
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_default_queue": FRAMES_QUEUE,
        "task_routes": {
            DETECT_TASK: {"queue": FRAMES_QUEUE},
            TRAJECTORY_TASK: {"queue": TRAJECTORY_QUEUE},
            RECONCILE_TASK: {"queue": TRAJECTORY_QUEUE},
            LIBRARY_SHARD_TASK: {"queue": LIBRARY_QUEUE},
            LIBRARY_GROUP_TASK: {"queue": LIBRARY_QUEUE},
            LIBRARY_MERGE_TASK: {"queue": LIBRARY_QUEUE},
        },
        "beat_schedule": {
            "reconcile": {"task": RECONCILE_TASK, "schedule": max(5.0, settings.stall_seconds / 4)},
        },
        # beat's state beside the rest of the deployment's, not in the directory the worker started in
        "beat_schedule_filename": str(settings.home / "celerybeat-schedule"),
        "worker_hijack_root_logger": False,
        "worker_send_task_events": False,
        "enable_utc": True,
    }


def client(settings: Settings) -> Celery:
    """A Celery app that only sends tasks by name (it imports no task code)."""
    app = Celery("posetrellis-client")
    app.conf.update(celery_config(settings))
    return app


def unique_node_name(prefix: str = "posetrellis") -> str:
    """A Celery node name (``-n``) no other worker has, now or later: ``PREFIX-HOSTNAME-PID-RANDOM@HOSTNAME``.

    The name is what the ``workers`` table and the chunks a worker holds are keyed by, so a restarted
    worker must not take over its predecessor's name (and with it the work that predecessor lost)."""
    host = socket.gethostname()
    return f"{prefix}-{host}-{os.getpid()}-{uuid.uuid4().hex[:8]}@{host}"


def queue_consumers(app: Celery, timeout: float = 1.0) -> dict[str, int] | None:
    """How many workers consume each of :data:`QUEUES` (by a broadcast to the workers, answered within
    ``timeout`` seconds); None when the broker cannot broadcast (the embedded SQLite broker) or is down."""
    try:
        answers = app.control.inspect(timeout=timeout).active_queues()
    except Exception:  # the broker is down, or its transport has no broadcast
        return None
    counts = dict.fromkeys(QUEUES, 0)
    for queues in (answers or {}).values():
        for q in queues or ():
            name = q.get("name") if isinstance(q, dict) else None
            if name in counts:
                counts[name] += 1
    return counts


def broker_reachable(app: Celery, timeout: float = 2.0) -> str | None:
    """None when the broker answers within ``timeout`` seconds, otherwise why not (one line)."""
    try:
        with app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=timeout)
            if hasattr(conn, "default_channel"):
                conn.default_channel  # noqa: B018 (opening the channel is the check)
    except Exception as exc:
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": ")
    return None
