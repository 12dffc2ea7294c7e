"""The Celery application of the workers: ``celery -A workers.app worker`` (or ``posetrellis worker``)."""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import threading
from typing import Any, ClassVar

from services.threads import default_single_threaded

# one pool process per core, each single-threaded (2 processes were slower than 1 on this 2-core
# machine before this); OpenCV's threads are limited per pool process below
default_single_threaded()

from celery import Celery, bootsteps  # noqa: E402
from celery.signals import worker_init, worker_process_init, worker_shutdown  # noqa: E402
from celery.utils.log import get_logger  # noqa: E402

from services.jobs import recovery  # noqa: E402
from services.jobs.queue import celery_config  # noqa: E402
from services.persistence import repositories as repo  # noqa: E402
from services.persistence.db import dispose_engines, private_session_factory  # noqa: E402
from services.settings import get_settings  # noqa: E402

log = get_logger(__name__)

app = Celery("posetrellis", include=["workers.tasks"])
app.conf.update(celery_config(get_settings()))


EXIT_AT_SHUTDOWN = "POSETRELLIS_EXIT_AT_SHUTDOWN"
"""Set to 1 (local pools, :func:`services.cli.jobs.start_local_workers`): the worker's main process exits at
once when its warm shutdown is over, without Python's teardown."""


class Liveness(bootsteps.StartStopStep):
    """The worker's heartbeat (a ``workers`` row, every ``POSETRELLIS_HEARTBEAT_SECONDS``) and, on each beat,
    the recovery of work that dead workers held (:func:`services.jobs.recovery.reconcile`): no separate
    beat process is needed for a killed worker's chunks to be sent again within seconds.

    Runs in the main process (the pool processes may all be busy), on the worker's timer (the event loop with
    Redis, a timer thread with the embedded broker, hence a database engine of its own), and from the
    moment the worker is told to stop on a thread of its own until it has stopped: a warm shutdown stops
    this step before the pool has finished its running tasks, and a worker that stopped beating then (or
    removed its row) had its running chunks sent again after ``POSETRELLIS_WORKER_DEAD_SECONDS`` and
    computed twice at once. (No thread before that: the pool forks replacement processes while it runs.)"""

    requires: ClassVar[set[str]] = {"celery.worker.components:Timer"}

    def __init__(self, parent: Any, **kwargs: Any) -> None:
        super().__init__(parent, **kwargs)
        self.tref: Any = None
        self.name = ""
        self.queues = ""
        self.factory: Any = None
        self.stopped = threading.Event()
        self.thread: threading.Thread | None = None

    def start(self, worker: Any) -> None:
        settings = get_settings()
        self.name = str(worker.hostname)
        self.queues = ",".join(sorted(worker.app.amqp.queues.consume_from or ()))[:200]
        self.factory = private_session_factory(settings.database_url)
        self._beat(reconcile=False)
        self.tref = worker.timer.call_repeatedly(settings.heartbeat_seconds, self._beat, priority=10)
        worker_shutdown.connect(self._finish, weak=False)

    def stop(self, worker: Any) -> None:
        if self.tref is not None:
            self.tref.cancel()
            self.tref = None
        if self.thread is None and self.factory is not None:
            every = get_settings().heartbeat_seconds
            self.thread = threading.Thread(target=self._loop, args=(every,), name="liveness", daemon=True)
            self.thread.start()

    def _finish(self, **kwargs: object) -> None:
        # the worker has stopped (a warm shutdown: its pool has finished every task it held)
        self.stopped.set()
        if self.thread is not None:
            self.thread.join(timeout=30)
        if self.factory is not None:
            try:
                with self.factory.begin() as s:
                    repo.forget_worker(s, self.name)
            except Exception:  # shutting down: the row then simply goes silent
                log.warning("could not remove worker %s from the workers table", self.name)
        if os.environ.get(EXIT_AT_SHUTDOWN) == "1":
            # everything is stopped, acknowledged and recorded: leave without the interpreter's teardown of
            # numba, OpenCV and the rest (a second or more, which the command that started this pool waited for)
            if self.factory is not None:
                with contextlib.suppress(Exception):
                    self.factory.kw["bind"].dispose()  # the database sees its connection closed, not dropped
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            code = getattr(kwargs.get("sender"), "exitcode", None)
            os._exit(code if isinstance(code, int) else 0)

    def _loop(self, every: float) -> None:
        while not self.stopped.wait(every):
            self._beat()

    def _beat(self, reconcile: bool = True) -> None:
        settings = get_settings()
        try:
            with self.factory.begin() as s:
                repo.heartbeat(s, self.name, socket.gethostname(), os.getpid(), self.queues)
            if reconcile:
                with self.factory.begin() as s:
                    sent = recovery.reconcile(s, app, settings.stall_seconds, settings.worker_dead_seconds)
                if sent["chunks"] or sent["trajectories"]:
                    log.warning("sent again work that was lost: %s", sent)
        except Exception as exc:  # the database may be restarting: beat again next time
            log.warning("heartbeat of %s failed: %s: %s", self.name, type(exc).__name__, exc)


app.steps["worker"].add(Liveness)


class BrokerPolling(bootsteps.StartStopStep):
    """Polls a broker that cannot push messages (the embedded SQLite broker) every
    ``POSETRELLIS_BROKER_POLL_SECONDS`` instead of kombu's second. kombu's SQLAlchemy transport hands every
    transport option to ``create_engine``, so the interval is set on the consumer's transport here."""

    requires: ClassVar[set[str]] = {"celery.worker.consumer.connection:Connection"}

    def start(self, consumer: Any) -> None:
        transport = consumer.connection.transport
        if getattr(transport, "polling_interval", None) is not None:
            transport.polling_interval = get_settings().broker_poll_seconds


app.steps["consumer"].add(BrokerPolling)


@worker_init.connect
def _warm_up(**_: object) -> None:
    # a worker that cannot reach its database could take tasks it can never finish: it stops before it
    # reports ready, with one line naming the database (SystemExit passes through Celery's signal dispatch)
    from services.persistence.db import database_problem

    settings = get_settings()
    down = database_problem(settings.database_url)
    if down is not None:
        from sqlalchemy.engine import make_url

        where = make_url(settings.database_url).render_as_string(hide_password=True)
        print(f"posetrellis worker: cannot reach the database {where}: {down}", file=sys.stderr, flush=True)
        raise SystemExit(2)
    # loaded once in the main process, before the pool forks: every pool process inherits the library's
    # mapping (jobs naming it find it in load_library's cache) and the unfinished jobs' voxel lookups and
    # empty-scene seeds, instead of each process making them on its first task
    from services.jobs.runners import use_warm_cache, warm_up

    library = os.environ.get("POSETRELLIS_LIBRARY")
    try:
        # the pool processes inherit the store too: a chunk of a job that started after this warm-up loads the
        # lookup and the empty scene that another process made (or waits for the one making it)
        use_warm_cache(settings)
        warmed = warm_up(settings, library)
    except Exception as exc:  # the database may be down or a job broken: the tasks will say so
        log.warning("warm-up skipped: %s: %s", type(exc).__name__, exc)
        if library:
            from services.hypotheses import load_library

            load_library(library)
        return
    finally:
        dispose_engines()  # no connection of the main process goes to the pool processes
    if warmed:
        log.info("warmed up for jobs %s", warmed)


@worker_process_init.connect
def _after_fork(**_: object) -> None:
    # pooled database connections must not be shared across forked processes
    dispose_engines()
    import cv2

    cv2.setNumThreads(1)
