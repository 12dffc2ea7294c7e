"""The Celery application of the workers: ``celery -A workers.app worker`` (or ``posetrellis worker``)."""

from __future__ import annotations

import os

from services.threads import default_single_threaded

# one pool process per core, each single-threaded (2 processes were slower than 1 on this 2-core
# machine before this); OpenCV's threads are limited per pool process below
default_single_threaded()

from celery import Celery  # noqa: E402
from celery.signals import worker_init, worker_process_init  # noqa: E402

from services.jobs.queue import celery_config  # noqa: E402
from services.persistence.db import dispose_engines  # noqa: E402
from services.settings import get_settings  # noqa: E402

app = Celery("posetrellis", include=["workers.tasks"])
app.conf.update(celery_config(get_settings()))


@worker_init.connect
def _preload_library(**_: object) -> None:
    # loaded (memory-mapped) once in the main process, before the pool forks: every pool process
    # inherits the same mapping, and jobs naming this library find it in load_library's cache
    path = os.environ.get("POSETRELLIS_LIBRARY")
    if path:
        from services.hypotheses import load_library

        load_library(path)


@worker_process_init.connect
def _after_fork(**_: object) -> None:
    # pooled database connections must not be shared across forked processes
    dispose_engines()
    import cv2

    cv2.setNumThreads(1)
