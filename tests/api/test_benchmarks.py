"""``GET /v1/benchmarks/{id}``: the table from each finished job's table input, built once and kept."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import delete

from services.bench.table import table_rows
from services.jobs.status import job_result
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import FrameResult, Job
from services.pipeline.records import FrameObservation, PersonAnswer, Pose3D
from tests.api.conftest import upload, zipped

pytestmark = pytest.mark.integration


def finish(settings, job_id: int, errors: list[float]) -> None:
    """Leave a job as a worker would: done, with an answer and its error per frame."""
    answers = [
        PersonAnswer(
            frame_index=i,
            person_id=0,
            online=Pose3D(np.zeros(3), None, None, e),
            smoothed=Pose3D(np.zeros(3), None, None, e - 1.0),
            root_error_cm=1.0,
            log_likelihood=None,
            candidate_count=1,
            seconds=0.25,
        )
        for i, e in enumerate(errors)
    ]
    with transaction(settings.database_url) as s:
        repo.upsert_observations(
            s, job_id, [FrameObservation(index=i, people=(), timings_ms={}, seconds=0.5) for i in range(len(errors))]
        )
        repo.upsert_answers(s, job_id, answers)
        row = s.get(Job, job_id)
        row.status, row.stage, row.summary = "done", "done", {"frames": len(errors)}
        row.timings = {"detect_task_seconds": 1.0, "trajectory_seconds": 0.5}


def test_the_table_comes_from_each_finished_jobs_table_input_built_once(api, ada, scene_zip, pg_settings, tmp_path):
    from tests.helpers.scenes import write_scene

    other = zipped(write_scene(tmp_path / "other", n_frames=3, seed=3))
    ids = [upload(api, ada, scene_zip)["id"], upload(api, ada, other, "other.zip")["id"]]
    r = api.post("/v1/benchmarks", headers=ada, json={"name": "t", "sequence_ids": ids, "configs": ["track-only"]})
    assert r.status_code == 202, r.text
    bench = r.json()
    first, second = sorted(row["job_id"] for row in bench["rows"])
    finish(pg_settings, first, [12.0, 8.0, 20.0])
    table = api.get(f"/v1/benchmarks/{bench['id']}", headers=ada).json()["table"]
    with transaction(pg_settings.database_url) as s:
        stored = s.get(Job, first).table_input
        assert s.get(Job, second).table_input is None  # not finished: nothing kept
        doc = job_result(s, first)
    assert doc["config"]["name"] == "single"  # track-only is the single configuration without a library
    expected = table_rows([{**doc, "config": {"name": "track-only"}}], ["track-only"], sequences=["scene", "other"])
    assert stored is not None and [f["people"][0]["error_cm"] for f in stored["frames"]] == [12.0, 8.0, 20.0]
    # the API's rows (its TableRow model) hold what table_rows computes from the whole result
    assert [{k: row[k] for k in e} for row, e in zip(table, expected, strict=True)] == expected
    assert table[0]["mean_cm"] == pytest.approx(40.0 / 3) and table[1]["status"] == "missing"

    # the next request reads the kept input: the stored answers are no longer read for the finished job
    with transaction(pg_settings.database_url) as s:
        s.execute(delete(FrameResult).where(FrameResult.job_id == first))
    finish(pg_settings, second, [4.0, 6.0, 8.0])
    again = api.get(f"/v1/benchmarks/{bench['id']}", headers=ada).json()["table"]
    assert again[0] == table[0] and again[1]["mean_cm"] == pytest.approx(6.0)
    assert again[2]["sequence"] == "all" and again[2]["mean_cm"] == pytest.approx(58.0 / 6)
