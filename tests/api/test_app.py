import io
import json
import zipfile

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.schema import upgrade_database
from services.settings import Settings
from tests.helpers.scenes import write_scene


@pytest.fixture
def settings(tmp_path):
    s = Settings(home=tmp_path / "home")
    s.ensure_home()
    upgrade_database(s.database_url)
    return s


@pytest.fixture
def api(settings):
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def token(settings):
    with transaction(settings.database_url) as s:
        return repo.create_user(s, "ada")[1]


def zipped(folder):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(folder).as_posix())
    return buf.getvalue()


def test_health_needs_no_token(api):
    assert api.get("/health").json() == {"status": "ok"}


def test_every_other_route_needs_a_valid_token(api):
    r = api.get("/jobs")
    assert r.status_code == 401 and "Authorization: Bearer" in r.json()["detail"]
    r = api.get("/jobs", headers={"Authorization": "Bearer nope"})
    assert r.status_code == 401 and r.json()["detail"] == "unknown or revoked API token"


def test_upload_create_job_and_poll(api, token, tmp_path):
    auth = {"Authorization": f"Bearer {token}"}
    seq = write_scene(tmp_path / "scene", n_frames=3)
    r = api.post("/sequences", headers=auth, files={"file": ("scene.zip", zipped(seq), "application/zip")})
    assert r.status_code == 201, r.text
    doc = r.json()
    assert doc["frames"] == 3 and doc["cameras"] == ["cam0", "cam1", "cam2"] and doc["has_groundtruth"]
    again = api.post("/sequences", headers=auth, files={"file": ("copy.zip", zipped(seq), "application/zip")})
    assert again.json()["id"] == doc["id"]  # same content, stored once
    r = api.post("/jobs", headers=auth, json={"sequence_id": doc["id"], "config": "single", "chunk_size": 2})
    assert r.status_code == 201, r.text
    job = r.json()
    assert (
        job["status"] == "queued" and job["frames_total"] == 3 and job["progress"] == {"detect": 0.0, "trajectory": 0.0}
    )
    assert api.get(f"/jobs/{job['id']}", headers=auth).json()["id"] == job["id"]
    r = api.get(f"/jobs/{job['id']}/result", headers=auth)
    assert r.status_code == 409 and "poll GET /jobs" in r.json()["detail"]
    assert [j["id"] for j in api.get("/jobs", headers=auth).json()] == [job["id"]]


def test_bad_requests_get_actionable_4xx(api, token, tmp_path):
    auth = {"Authorization": f"Bearer {token}"}
    r = api.post("/sequences", headers=auth, files={"file": ("x.rar", b"abc", "application/octet-stream")})
    assert r.status_code == 422 and ".zip or .tar.gz" in r.json()["detail"]
    r = api.post("/sequences", headers=auth, files={"file": ("x.zip", b"not a zip", "application/zip")})
    assert r.status_code == 422 and "not a valid zip" in r.json()["detail"]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("calibration.json", json.dumps({"fps": 20, "cameras": []}))
    r = api.post("/sequences", headers=auth, files={"file": ("x.zip", buf.getvalue(), "application/zip")})
    assert r.status_code == 422 and "at least one camera" in r.json()["detail"]
    r = api.post("/jobs", headers=auth, json={"sequence_id": 999, "config": "single"})
    assert r.status_code == 404 and "no sequence 999" in r.json()["detail"]
    r = api.post("/jobs", headers=auth, json={"sequence_id": 1, "config": "bogus"})
    assert r.status_code == 422 and "unknown configuration 'bogus'" in r.json()["detail"]
    r = api.post("/jobs", headers=auth, json={"sequence_id": 1, "config": "papf"})
    assert r.status_code == 422 and "not available yet" in r.json()["detail"]
    assert api.get("/jobs/12345", headers=auth).status_code == 404
    r = api.post("/submissions", headers=auth, json={"name": "b", "sequence_ids": [7], "configs": ["single"]})
    assert r.status_code == 404 and "no sequences [7]" in r.json()["detail"]


def test_a_benchmark_submission_groups_jobs(api, token, tmp_path):
    auth = {"Authorization": f"Bearer {token}"}
    ids = []
    for k in range(2):
        seq = write_scene(tmp_path / f"scene{k}", n_frames=2, seed=k)
        ids.append(
            api.post("/sequences", headers=auth, files={"file": ("s.zip", zipped(seq), "application/zip")}).json()["id"]
        )
    r = api.post("/submissions", headers=auth, json={"name": "bench", "sequence_ids": ids, "configs": ["single"]})
    assert r.status_code == 201
    sub = r.json()
    assert len(sub["jobs"]) == 2
    got = api.get(f"/submissions/{sub['id']}", headers=auth).json()
    assert got["total"] == 2 and got["done"] == 0
    assert {j["id"] for j in api.get(f"/jobs?submission_id={sub['id']}", headers=auth).json()} == set(sub["jobs"])
