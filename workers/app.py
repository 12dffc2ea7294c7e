"""The Celery application of the workers: ``celery -A workers.app worker`` (or ``posetrellis worker``)."""

from __future__ import annotations

import os

from celery import Celery
from celery.signals import worker_init, worker_process_init

from services.jobs.queue import celery_config
from services.persistence.db import dispose_engines
from services.settings import get_settings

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
