"""Every /v1 route with two users: each sees only their own sequences, jobs, benchmarks and results."""

from __future__ import annotations

import pytest

from services.jobs import registry
from services.persistence.db import transaction
from services.persistence.models import Job
from tests.api.conftest import upload

pytestmark = pytest.mark.integration


def test_health_names_what_is_up_without_a_token(api):
    r = api.get("/v1/health")
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["status"] == "ok" and doc["database"]["ok"] and doc["broker"]["ok"]
    assert doc["workers"] == {"frames": 0, "trajectory": 0, "library": 0}


def test_health_is_503_naming_the_broker_when_it_is_down(pg_settings):
    from fastapi.testclient import TestClient

    from api.app import create_app

    down = pg_settings.model_copy(update={"broker_url": "redis://127.0.0.1:1/0"})
    with TestClient(create_app(down)) as c:
        r = c.get("/v1/health")
    assert r.status_code == 503
    doc = r.json()
    assert doc["status"] == "unavailable" and doc["database"]["ok"] and not doc["broker"]["ok"]
    assert doc["broker"]["detail"]


def test_the_old_unversioned_routes_are_gone(api, ada):
    assert api.get("/jobs", headers=ada).status_code == 404
    assert api.get("/submissions/1", headers=ada).status_code == 404


def test_every_route_needs_a_valid_token(api):
    for method, path in [
        ("get", "/v1/sequences"),
        ("get", "/v1/sequences/1"),
        ("delete", "/v1/sequences/1"),
        ("get", "/v1/jobs"),
        ("get", "/v1/jobs/1"),
        ("get", "/v1/jobs/1/result"),
        ("post", "/v1/jobs/1/cancel"),
        ("get", "/v1/benchmarks/1"),
        ("get", "/v1/libraries"),
    ]:
        r = getattr(api, method)(path)
        assert r.status_code == 401 and "Authorization: Bearer" in r.json()["detail"], (path, r.text)
        r = getattr(api, method)(path, headers={"Authorization": "Bearer nope"})
        assert r.status_code == 401 and r.json()["detail"] == "unknown or revoked API token", path


def test_sequences_are_per_user_even_with_the_same_content(api, ada, bob, scene_zip):
    a = upload(api, ada, scene_zip)
    assert a["frames"] == 3 and a["cameras"] == ["cam0", "cam1", "cam2"] and a["has_groundtruth"]
    assert a["created_at"].endswith(("+00:00", "Z"))
    assert upload(api, ada, scene_zip, "again.zip")["id"] == a["id"]  # the same user's same content: one record
    b = upload(api, bob, scene_zip)
    assert b["id"] != a["id"] and b["content_hash"] == a["content_hash"]  # the bytes are shared, the records not
    assert [s["id"] for s in api.get("/v1/sequences", headers=ada).json()["items"]] == [a["id"]]
    assert [s["id"] for s in api.get("/v1/sequences", headers=bob).json()["items"]] == [b["id"]]
    assert api.get(f"/v1/sequences/{a['id']}", headers=ada).json()["id"] == a["id"]
    r = api.get(f"/v1/sequences/{a['id']}", headers=bob)
    assert r.status_code == 404 and f"no sequence {a['id']}" in r.json()["detail"]
    assert api.delete(f"/v1/sequences/{a['id']}", headers=bob).status_code == 404
    r = api.post("/v1/jobs", headers=bob, json={"sequence_id": a["id"], "config": "track-only"})
    assert r.status_code == 404
    r = api.post("/v1/benchmarks", headers=bob, json={"sequence_ids": [a["id"]], "configs": ["track-only"]})
    assert r.status_code == 404


def test_jobs_results_and_cancel_are_per_user(api, ada, bob, scene_zip, pg_settings):
    seq = upload(api, ada, scene_zip)
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "track-only", "chunk_size": 2})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] == "queued" and job["config"] == "track-only" and job["library"] is None
    assert job["progress"] == {"detect": {"done": 0, "total": 3}, "trajectory": {"done": 0, "total": 3}}
    got = api.get(f"/v1/jobs/{job['id']}", headers=ada).json()
    assert got["id"] == job["id"] and "no worker is consuming the queue 'frames'" in got["waiting"]
    assert [j["id"] for j in api.get("/v1/jobs", headers=ada).json()["items"]] == [job["id"]]
    assert api.get("/v1/jobs", headers=bob).json()["items"] == []
    for method, path in [
        ("get", f"/v1/jobs/{job['id']}"),
        ("get", f"/v1/jobs/{job['id']}/result"),
        ("post", f"/v1/jobs/{job['id']}/cancel"),
    ]:
        r = getattr(api, method)(path, headers=bob)
        assert r.status_code == 404 and f"no job {job['id']}" in r.json()["detail"], path
    r = api.get(f"/v1/jobs/{job['id']}/result", headers=ada)
    assert r.status_code == 409 and "until its status is succeeded" in r.json()["detail"]
    r = api.delete(f"/v1/sequences/{seq['id']}", headers=ada)
    assert r.status_code == 409 and str(job["id"]) in r.json()["detail"]
    r = api.post(f"/v1/jobs/{job['id']}/cancel", headers=ada)
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert api.post(f"/v1/jobs/{job['id']}/cancel", headers=ada).status_code == 409
    assert api.delete(f"/v1/sequences/{seq['id']}", headers=ada).status_code == 204
    assert api.get(f"/v1/sequences/{seq['id']}", headers=ada).status_code == 404
    assert api.get(f"/v1/jobs/{job['id']}", headers=ada).status_code == 404


def test_a_succeeded_job_gives_its_result_to_its_owner_only(api, ada, bob, scene_zip, pg_settings):
    seq = upload(api, ada, scene_zip)
    job = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "track-only"}).json()
    with transaction(pg_settings.database_url) as s:  # as a worker would leave it, with no answers
        row = s.get(Job, job["id"])
        row.status, row.stage, row.summary = "done", "done", {"frames": 3}
    r = api.get(f"/v1/jobs/{job['id']}/result", headers=ada)
    assert r.status_code == 200 and r.json()["version"] == 1 and r.json()["job"]["id"] == job["id"]
    assert api.get(f"/v1/jobs/{job['id']}", headers=ada).json()["status"] == "succeeded"
    assert api.get(f"/v1/jobs/{job['id']}/result", headers=bob).status_code == 404
    for fmt in ("trc", "bvh"):
        r = api.get(f"/v1/jobs/{job['id']}/result?format={fmt}", headers=ada)
        # a track-only result has no joints to write: refused in words, never a 5xx
        assert r.status_code in (200, 422), r.text
        if r.status_code == 422:
            assert r.json()["detail"].startswith(f"this result cannot be written as {fmt}")


def test_benchmarks_are_per_user(api, ada, bob, scene_zip, scene_dir, tmp_path):
    from tests.api.conftest import zipped
    from tests.helpers.scenes import write_scene

    other = zipped(write_scene(tmp_path / "other", n_frames=2, seed=3))
    ids = [upload(api, ada, scene_zip)["id"], upload(api, ada, other, "other.zip")["id"]]
    r = api.post("/v1/benchmarks", headers=ada, json={"name": "b", "sequence_ids": ids, "configs": ["track-only"]})
    assert r.status_code == 202, r.text
    bench = r.json()
    assert bench["total"] == 2 and bench["done"] == 0
    assert sorted(row["sequence_id"] for row in bench["rows"]) == sorted(ids)
    got = api.get(f"/v1/benchmarks/{bench['id']}", headers=ada).json()
    assert got["total"] == 2
    # Table 1 as bench table computes it: a row per sequence and one pooled, none finished yet
    assert [(t["config"], t["status"]) for t in got["table"]] == [("track-only", "missing")] * 3
    assert got["table"][-1]["sequence"] == "all" and got["table"][-1]["mean_cm"] is None
    assert api.get(f"/v1/benchmarks/{bench['id']}", headers=bob).status_code == 404
    jobs = api.get(f"/v1/jobs?benchmark_id={bench['id']}", headers=ada).json()["items"]
    assert {j["id"] for j in jobs} == {row["job_id"] for row in bench["rows"]}
    assert api.get(f"/v1/jobs?benchmark_id={bench['id']}", headers=bob).json()["items"] == []


def test_a_finished_track_only_job_fills_its_own_row_of_the_benchmark_table(api, ada, scene_zip, pg_settings):
    seq = upload(api, ada, scene_zip)
    r = api.post("/v1/benchmarks", headers=ada, json={"sequence_ids": [seq["id"]], "configs": ["track-only"]})
    assert r.status_code == 202, r.text
    bench = r.json()
    with transaction(pg_settings.database_url) as s:  # as a worker would leave it, with no answers
        row = s.get(Job, bench["rows"][0]["job_id"])
        row.status, row.stage, row.summary = "done", "done", {"frames": 3}
    table = api.get(f"/v1/benchmarks/{bench['id']}", headers=ada).json()["table"]
    assert [(t["config"], t["sequence"], t["status"]) for t in table] == [
        ("track-only", seq["name"], "done"),
        ("track-only", "all", "done"),
    ]


def test_a_job_without_library_is_refused_unless_track_only(api, ada, scene_zip):
    seq = upload(api, ada, scene_zip)
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "single"})
    assert r.status_code == 422 and "no default (POSETRELLIS_LIBRARY)" in r.json()["detail"]
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "single", "library": "nope"})
    assert r.status_code == 422 and "no library named 'nope'" in r.json()["detail"]
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "track-only", "library": "x"})
    assert r.status_code == 422 and "runs without a library" in r.json()["detail"]


def test_a_registered_library_is_listed_and_recorded_with_the_job(
    api, ada, bob, scene_zip, pg_settings, tiny_library_path
):
    with transaction(pg_settings.database_url) as s:
        lib = registry.register(s, tiny_library_path, "tiny")
        digest = lib.content_hash
    libs = api.get("/v1/libraries", headers=bob).json()["items"]
    assert [(x["name"], x["content_hash"]) for x in libs] == [("tiny", digest)]
    assert "path" not in libs[0]
    seq = upload(api, ada, scene_zip)
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "single", "library": "tiny"})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["library"] == "tiny" and job["library_hash"] == digest
    with transaction(pg_settings.database_url) as s:
        stored = s.get(Job, job["id"]).config
    assert stored["library_hash"] == digest and stored["library"] == str(tiny_library_path.resolve())


def test_bad_requests_get_actionable_json_4xx(api, ada):
    cases = [
        ({"sequence_id": 2**31, "config": "track-only"}, "sequence_id"),
        ({"sequence_id": 1, "config": "track-only", "bogus": 1}, "bogus"),
        ({"sequence_id": 1, "config": "track-only", "chunk_size": True}, "chunk_size"),
        ({"sequence_id": "1", "config": "track-only"}, "sequence_id"),
        ({"sequence_id": 1, "config": "nope"}, "config"),
    ]
    for body, field in cases:
        r = api.post("/v1/jobs", headers=ada, json=body)
        assert r.status_code == 422, (body, r.text)
        assert any(field in [str(x) for x in e["loc"]] for e in r.json()["detail"]), (body, r.text)
    for path in ("/v1/jobs/2147483648", "/v1/jobs/0", "/v1/sequences/99999999999999", "/v1/benchmarks/-1"):
        r = api.get(path, headers=ada)
        assert r.status_code == 422 and r.headers["content-type"] == "application/json", (path, r.text)
    assert api.get("/v1/jobs/2147483647", headers=ada).status_code == 404
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": 999999, "config": "track-only"})
    assert r.status_code == 404 and "no sequence 999999" in r.json()["detail"]
    r = api.post("/v1/jobs", headers=ada, json={"sequence_id": 1, "config": "track-only", "overrides": {"x": 1}})
    assert r.status_code in (404, 422)


def test_lists_are_paged(api, ada, tmp_path):
    from tests.api.conftest import zipped
    from tests.helpers.scenes import write_scene

    ids = [upload(api, ada, zipped(write_scene(tmp_path / f"s{k}", n_frames=1, seed=10 + k)))["id"] for k in range(3)]
    page = api.get("/v1/sequences?limit=2", headers=ada).json()
    assert [s["id"] for s in page["items"]] == ids[::-1][:2] and page["next_cursor"]
    rest = api.get(f"/v1/sequences?limit=2&cursor={page['next_cursor']}", headers=ada).json()
    assert [s["id"] for s in rest["items"]] == [ids[0]] and rest["next_cursor"] is None
    assert api.get("/v1/sequences?limit=0", headers=ada).status_code == 422


def test_a_database_that_is_down_is_named_by_health_and_every_route_is_503(pg_settings, ada):
    from fastapi.testclient import TestClient

    from api.app import create_app

    down = pg_settings.model_copy(update={"database_url": "postgresql+psycopg://postgres@127.0.0.1:1/none"})
    with TestClient(create_app(down), raise_server_exceptions=False) as c:
        r = c.get("/v1/health")
        assert r.status_code == 503 and not r.json()["database"]["ok"] and r.json()["database"]["detail"]
        r = c.get("/v1/jobs", headers=ada)
        assert r.status_code == 503 and "database is unavailable" in r.json()["detail"]


def test_timestamps_are_utc_with_an_offset_on_sqlite_too(tmp_path, scene_zip):
    from fastapi.testclient import TestClient

    from api.app import create_app
    from services.persistence.schema import upgrade_database
    from services.settings import Settings
    from tests.api.conftest import new_user

    s = Settings(home=tmp_path / "home")
    s.ensure_home()
    upgrade_database(s.database_url)
    auth = new_user(s)
    with TestClient(create_app(s)) as c:
        seq = upload(c, auth, scene_zip)
        job = c.post("/v1/jobs", headers=auth, json={"sequence_id": seq["id"], "config": "track-only"}).json()
        got = c.get(f"/v1/jobs/{job['id']}", headers=auth).json()
    for stamp in (seq["created_at"], got["created_at"]):
        assert stamp.endswith(("Z", "+00:00")), stamp
    assert got["waiting"] is None  # the embedded broker cannot say whether a worker listens


def test_progress_moves_per_frame_while_a_chunk_runs(api, ada, scene_zip, pg_settings):
    from services.persistence import repositories as repo

    seq = upload(api, ada, scene_zip)
    job = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "track-only"}).json()
    with transaction(pg_settings.database_url) as s:
        assert repo.start_chunk(s, job["id"], 0, "test:1") is not None
        repo.chunk_progress(s, job["id"], 0, 2)
    got = api.get(f"/v1/jobs/{job['id']}", headers=ada).json()
    assert got["status"] == "running" and got["progress"]["detect"] == {"done": 2, "total": 3}
