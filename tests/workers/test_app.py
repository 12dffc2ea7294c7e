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
