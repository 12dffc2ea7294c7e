"""What the tasks read from their worker."""

from __future__ import annotations

import pytest
from celery import Celery

from services.jobs.queue import FRAMES_QUEUE, QUEUES, TRAJECTORY_QUEUE, celery_config
from services.settings import Settings
from workers.tasks import consumes_frames


@pytest.mark.parametrize(
    ("selected", "expected"),
    [(None, True), ([TRAJECTORY_QUEUE], False), ([FRAMES_QUEUE, TRAJECTORY_QUEUE], True), ([FRAMES_QUEUE], True)],
)
def test_a_worker_takes_stage_one_work_exactly_when_it_consumes_the_frames_queue(tmp_path, selected, expected):
    """As ``celery worker --queues`` selects them (every queue when none is selected)."""
    app = Celery("t")
    app.conf.update(celery_config(Settings(home=tmp_path / "home")))
    assert set(QUEUES) >= {FRAMES_QUEUE, TRAJECTORY_QUEUE}
    if selected is not None:
        app.amqp.queues.select(selected)
    assert consumes_frames(app) is expected
