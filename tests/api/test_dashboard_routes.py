"""The routes the dashboard uses beyond the rest of /v1: the page itself, a job's per-frame answers, its
overlay images and the benchmark list (TestClient against the app on the real PostgreSQL)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from services.bench.dashboard import synthetic_answers, synthetic_job
from services.io.overlay import overlay_frame
from services.io.sequence import open_sequence
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import Job, SequenceRecord
from services.render.model import ModelRenderer
from tests.api.conftest import upload

pytestmark = pytest.mark.integration

FRAMES = 60


def user_id(settings, auth) -> int:
    with transaction(settings.database_url) as s:
        user = repo.user_for_token(s, auth["Authorization"].split()[1])
        assert user is not None
        return int(user.id)


@pytest.fixture(scope="module")
def finished(pg_settings):
    """A succeeded synthetic job of one user (as the bench stores it) and that user's token."""
    from tests.api.conftest import new_user

    auth = new_user(pg_settings)
    with transaction(pg_settings.database_url) as s:
        job_id = synthetic_job(s, pg_settings, user_id(pg_settings, auth), FRAMES)
    return job_id, auth


def png(response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def test_the_dashboard_is_served_at_the_root_with_a_strict_policy(api):
    r = api.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "script-src 'self'" in r.headers["content-security-policy"]
    assert '<script src="/dashboard/app.js" defer></script>' in r.text
    for asset, kind in (("app.js", "javascript"), ("app.css", "text/css")):
        r = api.get(f"/dashboard/{asset}")
        assert r.status_code == 200 and kind in r.headers["content-type"], asset
        assert r.headers["cache-control"] == "no-cache"
    assert api.get("/dashboard/nope.js").status_code == 404
    assert "/" not in api.get("/openapi.json").json()["paths"]


def test_frames_give_each_persons_answers_and_the_misses(api, pg_settings, finished, bob):
    job_id, auth = finished
    r = api.get(f"/v1/jobs/{job_id}/frames", headers=auth)
    assert r.status_code == 200, r.text
    doc = r.json()
    answers, _ = synthetic_answers(FRAMES)
    assert doc["status"] == "succeeded" and doc["frames"] == list(range(FRAMES)) and doc["fps"] > 0
    assert doc["joint_names"][:2] == ["torso", "head"] and len(doc["joint_names"]) == 8
    assert doc["evaluated"] == list(range(FRAMES))
    assert [k for k, m in enumerate(doc["missed"]) if m] == [49]  # every 50th frame is missed
    [person] = doc["people"]
    assert person["id"] == 0 and person["frames"] == [a.frame_index for a in answers]
    assert person["error_cm"] == [round(a.online.error_cm, 2) for a in answers]
    assert person["smoothed_error_cm"] == [round(a.smoothed.error_cm, 2) for a in answers]
    assert len(person["joints"][0]) == 24
    assert np.allclose(np.reshape(person["joints"][3], (8, 3)), answers[3].online.joints, atol=5e-4)
    assert np.allclose(person["root"][3], answers[3].online.root, atol=5e-4)
    # the same answers as the result document, in far fewer bytes
    result = api.get(f"/v1/jobs/{job_id}/result", headers=auth)
    online = [p["error_cm"] for f in result.json()["frames"] for p in f["people"]]
    assert person["error_cm"] == pytest.approx(online, abs=0.005)
    assert len(r.content) < len(result.content) / 4
    assert api.get(f"/v1/jobs/{job_id}/frames", headers=bob).status_code == 404
    # compressed for a client that accepts it (the bytes on the wire; httpx decompresses)
    zipped = api.get(f"/v1/jobs/{job_id}/frames", headers={**auth, "Accept-Encoding": "gzip"})
    assert zipped.headers["content-encoding"] == "gzip" and zipped.json() == doc
    assert int(zipped.headers["content-length"]) < len(r.content) / 3


def test_frames_of_a_job_without_answers_are_empty_lists(api, ada, scene_zip):
    seq = upload(api, ada, scene_zip)
    job = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "track-only"}).json()
    doc = api.get(f"/v1/jobs/{job['id']}/frames", headers=ada).json()
    assert doc["status"] == "queued" and doc["frames"] == [0, 1, 2]
    assert doc["people"] == [] and doc["evaluated"] == doc["missed"] == []


def test_an_overlay_draws_the_frames_answers_on_its_cameras(api, pg_settings, finished, bob):
    job_id, auth = finished
    with transaction(pg_settings.database_url) as s:
        path = s.get(SequenceRecord, s.get(Job, job_id).sequence_id).storage_path
    answers, _ = synthetic_answers(FRAMES)
    at = {a.frame_index: a for a in answers}
    renderer = ModelRenderer()
    with open_sequence(path) as seq:
        cams = seq.cameras
        w, h = seq.rig[cams[1]].width, seq.rig[cams[1]].height

        def expected(frame, cameras=None, scale=0.5):
            drawn = [(0, at[frame].online.angles, at[frame].online.root)] if frame in at else []
            return overlay_frame(seq, frame, drawn, renderer, cameras=cameras, scale=scale, label=f"frame {frame}")

        r = api.get(f"/v1/jobs/{job_id}/overlay?frame=10", headers={**auth, "Accept-Encoding": "gzip"})
        assert "content-encoding" not in r.headers  # a PNG is compressed already: not gzipped again
        whole = png(r)
        assert whole.shape == (h // 2, len(cams) * (w // 2), 3)
        assert np.array_equal(whole, expected(10))
        one = png(api.get(f"/v1/jobs/{job_id}/overlay?frame=10&camera={cams[1]}&scale=1", headers=auth))
        assert np.array_equal(one, expected(10, [cams[1]], 1.0))
        plain = overlay_frame(seq, 10, [], renderer, cameras=[cams[1]], scale=1.0, label="frame 10")
        assert (np.abs(one.astype(int) - plain).sum(axis=2) > 30).sum() > 200  # the person is drawn in
        # a missed frame has no answer: the images alone
        missed = png(api.get(f"/v1/jobs/{job_id}/overlay?frame=49&camera={cams[1]}&scale=1", headers=auth))
        assert 49 not in at and np.array_equal(missed, expected(49, [cams[1]], 1.0))
    r = api.get(f"/v1/jobs/{job_id}/overlay?frame=10", headers=auth)
    assert r.headers["cache-control"] == "private, max-age=3600"
    r = api.get(f"/v1/jobs/{job_id}/overlay?frame=10&camera=nope", headers=auth)
    assert r.status_code == 422 and r.json()["detail"] == f"no camera 'nope'; this sequence has {', '.join(cams)}"
    r = api.get(f"/v1/jobs/{job_id}/overlay?frame={FRAMES}", headers=auth)
    assert r.status_code == 422 and f"frame index {FRAMES} is not in this sequence" in r.json()["detail"]
    assert api.get(f"/v1/jobs/{job_id}/overlay?frame=-1", headers=auth).status_code == 422
    assert api.get(f"/v1/jobs/{job_id}/overlay?frame=1&scale=0", headers=auth).status_code == 422
    assert api.get(f"/v1/jobs/{job_id}/overlay?frame=1", headers=bob).status_code == 404


def test_an_unreadable_stored_frame_is_a_503_in_words(api, ada, scene_zip, pg_settings, tmp_path):
    from tests.api.conftest import zipped
    from tests.helpers.scenes import write_scene

    seq = upload(api, ada, zipped(write_scene(tmp_path / "damaged", n_frames=2, seed=21)))
    job = api.post("/v1/jobs", headers=ada, json={"sequence_id": seq["id"], "config": "track-only"}).json()
    with transaction(pg_settings.database_url) as s:
        folder = s.get(SequenceRecord, seq["id"]).storage_path
    (Path(folder) / "frames" / "cam0" / "000001.png").write_bytes(b"this is not a png")
    r = api.get(f"/v1/jobs/{job['id']}/overlay?frame=1", headers=ada)
    assert r.status_code == 503, r.text
    assert r.json()["detail"] == f"frame 1 of job {job['id']}'s stored sequence cannot be read; tell the operator"


def test_benchmarks_are_listed_per_user_with_their_counts(api, ada, bob, scene_zip, pg_settings):
    seq = upload(api, ada, scene_zip)
    ids = []
    for name in ("first", "second"):
        r = api.post(
            "/v1/benchmarks", headers=ada, json={"name": name, "sequence_ids": [seq["id"]], "configs": ["track-only"]}
        )
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    with transaction(pg_settings.database_url) as s:  # one of the first's jobs failed, as a worker leaves it
        job = s.query(Job).filter(Job.submission_id == ids[0]).one()
        job.status, job.error = "failed", "chunk 0: broken"
    page = api.get("/v1/benchmarks?limit=1", headers=ada).json()
    assert [(b["id"], b["name"], b["total"], b["done"], b["failed"]) for b in page["items"]] == [
        (ids[1], "second", 1, 0, 0)
    ]
    rest = api.get(f"/v1/benchmarks?cursor={page['next_cursor']}", headers=ada).json()
    assert [(b["id"], b["configs"], b["total"], b["failed"]) for b in rest["items"]] == [(ids[0], ["track-only"], 1, 1)]
    assert rest["next_cursor"] is None
    assert all(b["id"] not in ids for b in api.get("/v1/benchmarks", headers=bob).json()["items"])
