"""The worker application's own steps."""

from __future__ import annotations

from types import SimpleNamespace

from services.settings import get_settings


def test_a_polling_broker_is_polled_at_the_configured_interval():
    from workers.app import BrokerPolling, app

    # kombu's SQLAlchemy transport polls once a second by default; Redis's transport does not poll (None)
    sqlite = SimpleNamespace(connection=SimpleNamespace(transport=SimpleNamespace(polling_interval=1.0)))
    redis = SimpleNamespace(connection=SimpleNamespace(transport=SimpleNamespace(polling_interval=None)))
    step = BrokerPolling(SimpleNamespace(app=app))
    step.start(sqlite)
    step.start(redis)
    assert sqlite.connection.transport.polling_interval == get_settings().broker_poll_seconds == 0.1
    assert redis.connection.transport.polling_interval is None
    assert BrokerPolling in app.steps["consumer"]


def test_a_stopping_worker_beats_until_its_pool_has_finished(tmp_path, monkeypatch):
    """A warm shutdown stops the liveness step first and the pool's running tasks finish after: the worker must
    keep beating (its row stays, its last_seen moves) until the worker has stopped, then remove its row."""
    import time

    from celery.signals import worker_shutdown

    from services.persistence.db import transaction
    from services.persistence.models import Worker
    from services.persistence.schema import upgrade_database
    from workers.app import Liveness

    url = f"sqlite:///{tmp_path / 'db.sqlite'}"
    upgrade_database(url)
    monkeypatch.setenv("POSETRELLIS_DATABASE_URL", url)
    monkeypatch.setenv("POSETRELLIS_HEARTBEAT_SECONDS", "0.05")
    get_settings.cache_clear()
    cancelled = []
    timer = SimpleNamespace(call_repeatedly=lambda *a, **k: SimpleNamespace(cancel=lambda: cancelled.append(1)))

    class FakeWorker:  # hashable, as the signal's sender must be
        hostname = "w@h"
        app = SimpleNamespace(amqp=SimpleNamespace(queues=SimpleNamespace(consume_from=[])))

    worker = FakeWorker()
    worker.timer = timer

    def last_seen():
        with transaction(url) as s:
            row = s.get(Worker, "w@h")
            return None if row is None else row.last_seen

    step = Liveness(SimpleNamespace())
    try:
        step.start(worker)
        first = last_seen()
        step.stop(worker)  # the warm shutdown begins; the pool still runs tasks
        assert cancelled == [1] and first is not None
        deadline = time.monotonic() + 30
        while last_seen() == first and time.monotonic() < deadline:
            time.sleep(0.02)
        assert last_seen() > first  # still beating
        worker_shutdown.send(sender=worker)  # the worker has stopped
        assert last_seen() is None and not step.thread.is_alive()
    finally:
        worker_shutdown.disconnect(step._finish)
        get_settings.cache_clear()


def test_a_local_pool_stops_cleanly_and_exits_at_once(tmp_path, monkeypatch):
    """A real local pool (as ``posetrellis run`` starts it, with POSETRELLIS_EXIT_AT_SHUTDOWN): its warm shutdown
    still ends with its row removed from the workers table (the last thing it does), and it exits with 0."""
    from services.cli.jobs import start_local_workers, stop_local_workers, wait_ready
    from services.persistence.db import transaction
    from services.persistence.models import Worker
    from services.persistence.schema import upgrade_database
    from services.settings import Settings

    settings = Settings(home=tmp_path / "home")
    settings.ensure_home()
    upgrade_database(settings.database_url)
    proc, log = start_local_workers(settings, 1)
    try:
        wait_ready(proc, log)
        with transaction(settings.database_url) as s:
            assert [w.name for w in s.query(Worker)] != []
    finally:
        stop_local_workers(proc)
    assert proc.returncode == 0, log.read_text()[-2000:]
    with transaction(settings.database_url) as s:
        assert s.query(Worker).count() == 0
    assert "Warm shutdown" in log.read_text()
