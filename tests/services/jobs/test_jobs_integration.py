"""The job pipeline with real Celery worker processes on the real Redis and PostgreSQL of this machine.

Each test compares the job's result with the direct, queue-less run of the same configuration:
faults may delay a job but must not change its result.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from services.io.files import FormatError
from services.io.sequence import open_sequence
from services.jobs import submit
from services.jobs.configure import library_ref
from services.jobs.status import JobNotDone
from services.persistence.db import transaction
from services.persistence.schema import upgrade_database
from services.persistence.storage import store_sequence
from services.pipeline.config import job_config
from services.pipeline.run import run_direct
from tests.helpers.scenes import write_scene
from tests.helpers.servers import restart_postgres, restart_redis
from tests.services.jobs.conftest import FRAMES, REPO, cheap_config, comparable, redis_pg_deployment

pytestmark = pytest.mark.integration


def test_two_workers_give_the_direct_result(redis_pg, scene, direct):
    redis_pg.start_worker()
    redis_pg.start_worker()
    job_id = redis_pg.submit(scene, cheap_config())
    status = redis_pg.wait(job_id)
    assert status["status"] == "done", status["error"]
    assert status["frames_detected"] == status["frames_tracked"] == FRAMES
    assert status["progress"] == {"detect": 1.0, "trajectory": 1.0}
    doc = redis_pg.result(job_id)
    assert comparable(doc) == comparable(direct)
    # every chunk of 2 frames done, each by a pool process of the two workers (which one takes which chunk
    # is up to the broker)
    chunks = redis_pg.chunks(job_id)
    assert [(c.chunk, c.first_index, c.last_index, c.status) for c in chunks] == [
        (k, 2 * k, 2 * k + 1, "done") for k in range(FRAMES // 2)
    ]
    pool = redis_pg.pool_workers()
    assert len(pool) == 2 and {c.worker for c in chunks} <= pool
    assert doc["summary"]["root_evaluated_person_frames"] > 0
    # two true people in each of the 12 frames, each answered or missed, never dropped
    s = doc["summary"]
    assert s["person_frames_truth"] == 2 * FRAMES and s["answered"] + s["missed"] == 2 * FRAMES
    assert [f["truth"]["people"] for f in doc["frames"]] == [2] * FRAMES


def test_with_a_library_the_job_estimates_poses_like_the_direct_run(redis_pg, scene, tiny_library_path):
    from services.hypotheses import load_library

    lib = load_library(tiny_library_path)
    config = job_config(
        "single",
        {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}},
        chunk_size=6,
        library=library_ref(tiny_library_path),
    )
    assert config.stages == ("preprocess", "hypotheses", "verify", "track")
    with open_sequence(scene) as seq:
        reference = run_direct(seq, config, library=lib)
    redis_pg.start_worker()
    redis_pg.start_worker()
    job_id = redis_pg.submit(scene, config)
    status = redis_pg.wait(job_id)
    assert status["status"] == "done", status["error"]
    doc = redis_pg.result(job_id)
    assert comparable(doc) == comparable(reference)
    people = [p for f in doc["frames"] for p in f["people"]]
    assert all(p["joints"] is not None and len(p["angles"]) == 13 and p["candidates"] > 0 for p in people)
    # the answer is the best verified hypothesis, and its score comes with it
    assert all(isinstance(p["log_likelihood"], float) for p in people)
    errors = [p["error_cm"] for p in people if p["error_cm"] is not None]
    assert errors and doc["summary"]["mean_error_cm"] == pytest.approx(sum(errors) / len(errors))
    assert doc["summary"]["mean_error_cm"] < 60.0  # the tiny library, single frames: coarse, but on the person
    hyps = doc["config"]["likelihoods"]
    assert hyps["format"] == "posetrellis-likelihoods" and hyps["provenance"]["sequences"]


def test_a_worker_killed_mid_task_loses_nothing(redis_pg, scene, direct):
    redis_pg.start_worker()
    redis_pg.start_worker()
    job_id = redis_pg.submit(scene, cheap_config())
    victim = None
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline:
        for c in redis_pg.chunks(job_id):
            if c.status != "done" and c.started_at is not None and c.worker:
                victim = (c.chunk, int(c.worker.rsplit(":", 1)[1]))
                break
        time.sleep(0.05)
    assert victim is not None, "no chunk was seen running"
    os.kill(victim[1], signal.SIGKILL)  # the pool process running the chunk
    status = redis_pg.wait(job_id)
    assert status["status"] == "done", status["error"]
    killed = next(c for c in redis_pg.chunks(job_id) if c.chunk == victim[0])
    assert killed.status == "done" and killed.attempts >= 2
    assert comparable(redis_pg.result(job_id)) == comparable(direct)


def test_a_worker_killed_whole_is_replaced_without_waiting_for_the_broker(tmp_path, scene, direct):
    """A worker (main process and pool) SIGKILLed while it holds a chunk; a new worker starts. There is no
    beat, the test does not reconcile, and the stall time and Redis's visibility timeout are far beyond the
    test's timeout: only the workers' liveness (the new worker sees the old one silent) can send the chunk
    again. The result is the undisturbed one."""
    with redis_pg_deployment(tmp_path, stall_seconds=600.0, heartbeat_seconds=1.0, worker_dead_seconds=4.0) as dep:
        first = dep.start_worker()
        job_id = dep.submit(scene, cheap_config())
        held = None
        deadline = time.monotonic() + 60
        while held is None and time.monotonic() < deadline:
            held = next((c.chunk for c in dep.chunks(job_id) if c.status == "running" and c.node), None)
            time.sleep(0.02)
        assert held is not None, "no chunk was seen running"
        os.killpg(first.pid, signal.SIGKILL)  # the whole worker: main process and its pool
        first.wait()
        killed_at = time.monotonic()
        dep.start_worker()
        status = dep.poll(job_id, timeout=150)
        recovered = time.monotonic() - killed_at
        assert status["status"] == "done", status["error"]
        assert comparable(dep.result(job_id)) == comparable(direct)
        chunk = next(c for c in dep.chunks(job_id) if c.chunk == held)
        assert chunk.status == "done" and chunk.attempts >= 2
        assert chunk.node is not None and chunk.node.startswith("w1@")  # redone by the new worker
        print(f"job finished {recovered:.1f} s after its worker was killed")


def test_a_redis_restart_delays_but_does_not_break_a_job(redis_pg, scene, direct):
    """Deployed as in docker-compose: a frames worker and a trajectory worker whose beat re-sends lost work."""
    redis_pg.start_worker(queues="frames")
    redis_pg.start_worker(queues="trajectory", beat=True)
    job_id = redis_pg.submit(scene, cheap_config())
    deadline = time.monotonic() + 60
    while not any(c.status == "done" for c in redis_pg.chunks(job_id)) and time.monotonic() < deadline:
        time.sleep(0.1)
    restart_redis()  # every queued message is gone: the beat's reconcile task must send them again
    status = redis_pg.poll(job_id)
    assert status["status"] == "done", status["error"]
    assert comparable(redis_pg.result(job_id)) == comparable(direct)


def test_a_database_restart_delays_but_does_not_break_a_job(redis_pg, scene, direct):
    redis_pg.start_worker()
    redis_pg.start_worker()
    job_id = redis_pg.submit(scene, cheap_config())
    deadline = time.monotonic() + 60
    while not any(c.status == "done" for c in redis_pg.chunks(job_id)) and time.monotonic() < deadline:
        time.sleep(0.1)
    restart_postgres()
    status = redis_pg.wait(job_id)
    assert status["status"] == "done", status["error"]
    assert comparable(redis_pg.result(job_id)) == comparable(direct)


def test_a_frame_that_fails_for_good_fails_the_job_with_the_reason(redis_pg, tmp_path):
    with pytest.raises(FormatError, match=r"000004\.png: not a readable image"):  # refused when stored
        store_sequence(write_scene(tmp_path / "broken", n_frames=6, corrupt_frame=4), redis_pg.settings.sequences_dir)
    # a stored frame that became unreadable later (damaged storage) fails the job, naming the frame
    stored = store_sequence(write_scene(tmp_path / "fine", n_frames=6), redis_pg.settings.sequences_dir)
    (stored.path / "frames" / "cam0" / "000004.png").write_bytes(b"this is not a png")
    redis_pg.start_worker()
    upgrade_database(redis_pg.settings.database_url)
    with transaction(redis_pg.settings.database_url) as s:
        job_id = submit.create_job(s, submit.record_sequence(s, stored).id, cheap_config(chunk_size=3)).id
        submit.enqueue(s, redis_pg.app, job_id)
    status = redis_pg.wait(job_id, timeout=120)
    assert status["status"] == "failed"
    assert status["error"].startswith("chunk ") and "frames/cam0/000004.png" in status["error"], status["error"]
    assert str(redis_pg.settings.home) not in status["error"]  # shown over HTTP: no server folder
    with pytest.raises(JobNotDone, match="is failed, not done"):
        redis_pg.result(job_id)


def test_embedded_run_command_matches_the_direct_result(tmp_path, scene):
    """`posetrellis run` on the embedded default (SQLite database and broker, its own worker pool)."""
    env = dict(os.environ, POSETRELLIS_HOME=str(tmp_path / "home"), PYTHONWARNINGS="ignore")
    for key in ("POSETRELLIS_DATABASE_URL", "POSETRELLIS_BROKER_URL"):
        env.pop(key, None)
    out = tmp_path / "result.json"
    cmd = [
        sys.executable,
        "-m",
        "services.cli",
        "run",
        str(scene),
        "--config",
        "single",
        "--out",
        str(out),
        "--workers",
        "2",
        "--chunk-size",
        "10",
        "--set",
        "preprocess.warmup_frames=5",
        "--timeout",
        "300",
        "--timeline",
        str(tmp_path / "timeline.json"),
    ]
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "result written to" in done.stdout and "CPU of the command and its pool" in done.stdout
    # the timeline: both chunks and the trajectory stage's runs on the pool's processes, between the marks
    timeline = json.loads((tmp_path / "timeline.json").read_text())
    marks, spans = timeline["marks"], timeline["spans"]
    assert sorted(s["chunk"] for s in spans if s["kind"] == "detect") == [0, 1]
    assert sum(s["frames"] for s in spans if s["kind"] == "trajectory") == FRAMES
    assert all(marks["enqueued"] <= s["start"] <= s["end"] <= marks["job done"] for s in spans)
    # the result is written as soon as the job is done, while the pool stops
    assert marks["job done"] <= marks["result written"] <= marks["pool stopped"] and len(timeline["use"]) == 2
    assert marks["enqueued"] <= marks["prepared"] <= marks["job done"]
    doc = json.loads(out.read_text())
    assert doc["config"]["preprocess"]["chunk_frames"] == 10 and doc["config"]["stages"] == ["preprocess", "track"]
    assert doc["config"]["preprocess"]["warmup_frames"] == 5  # --set, stored with the result
    home = tmp_path / "home"
    assert (home / "posetrellis.db").exists() and (home / "broker.db").exists()
    # the voxel lookup and the empty scene, made once, kept for the next pool
    kept = {kind: list((home / "cache" / kind).glob("*.npz")) for kind in ("lookup", "empty_scene")}
    assert [len(v) for v in kept.values()] == [1, 1]
    with open_sequence(scene) as seq:
        reference = run_direct(seq, job_config("single", {"preprocess": {"warmup_frames": 5}}, chunk_size=10))
    assert comparable(doc) == comparable(reference)
    # a second run loads them (the command, the pool's warm-up or its chunks): the same result, nothing made again
    inodes = {p: p.stat().st_ino for v in kept.values() for p in v}  # an entry made again is a new file
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    assert comparable(json.loads(out.read_text())) == comparable(reference)
    assert {p: p.stat().st_ino for v in kept.values() for p in v} == inodes
    assert [len(list((home / "cache" / kind).glob("*.npz"))) for kind in kept] == [1, 1]


@pytest.mark.parametrize(
    ("config", "says", "extra"),
    [
        ("st-det-pred", "needs an exemplar library", []),
        ("papf", "has no groundtruth_angles.json", []),
        ("single", "preprocess.bgs_scale", ["--set", "preprocess.bgs_scale=2"]),
        ("single", "unknown configuration parameter(s): bgs_scale", ["--set", "bgs_scale=0.25"]),
    ],
)
def test_run_refuses_a_configuration_without_what_it_needs(tmp_path, scene, config, says, extra):
    env = dict(os.environ, POSETRELLIS_HOME=str(tmp_path / "home"))
    for key in ("POSETRELLIS_DATABASE_URL", "POSETRELLIS_BROKER_URL"):
        env.pop(key, None)
    out = tmp_path / "r.json"
    cmd = [sys.executable, "-m", "services.cli", "run", str(scene), "--config", config, "--out", str(out), *extra]
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    line = done.stderr.strip()
    assert line.count("\n") == 0 and says in line and (extra or config in line), line
    assert not out.exists()


def _kill_between_checkpoints(redis_pg, job_id: int, trajectory: subprocess.Popen[bytes]) -> bool:
    """Kill the trajectory worker's pool once the job has a checkpoint short of its last frame; whether it did."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        job = redis_pg.job(job_id)
        frames, blob = redis_pg.checkpoint(job_id)
        if 0 < frames < FRAMES and blob:
            for pid in redis_pg.pool_pids(trajectory):
                os.kill(pid, signal.SIGKILL)
            return True
        if job.status in ("done", "failed"):
            return False
        time.sleep(0.02)
    return False


def test_a_temporal_job_killed_mid_window_gives_the_undisturbed_result(redis_pg, scene, tiny_library_path):
    """s-det-pred: the trajectory worker is killed after its first checkpoint; the redelivered task resumes
    there, recomputes the frames after it (drawing the same predictions) and the result is the direct run's."""
    from services.hypotheses import load_library

    config = job_config(
        "s-det-pred",
        {
            "preprocess": {"warmup_frames": 3, "seed_median_frames": 6},
            "verify": {"max_hypotheses": 40},
            "temporal": {"window": 6, "n_best": 50, "predictions": 20},
        },
        chunk_size=6,
        library=library_ref(tiny_library_path),
    )
    with open_sequence(scene) as seq:
        reference = run_direct(seq, config, library=load_library(tiny_library_path))
    redis_pg.start_worker(queues="frames")
    trajectory = redis_pg.start_worker(
        queues="trajectory", beat=True, env={"POSETRELLIS_TRAJECTORY_CHECKPOINT_FRAMES": "5"}
    )
    job_id = redis_pg.submit(scene, config)
    assert _kill_between_checkpoints(redis_pg, job_id, trajectory), (
        "the trajectory stage was not seen between checkpoints"
    )
    status = redis_pg.wait(job_id, timeout=400)
    assert status["status"] == "done", status["error"]
    doc = redis_pg.result(job_id)
    assert comparable(doc) == comparable(reference)
    assert doc["predictions"] == reference["predictions"] and doc["predictions"]["predicted"] > 0
    people = [p for f in doc["frames"] for p in f["people"]]
    assert people and all(p["smoothed"] is not None for p in people if p["joints"] is not None)
    assert doc["config"]["name"] == "s-det-pred" and doc["config"]["motion"]["provenance"]["clips"]


def test_a_papf_job_killed_mid_sequence_gives_the_direct_result(redis_pg, tmp_path):
    """papf: stage 1 without a library, the particle filter in the trajectory worker; the worker is killed
    after a checkpoint, the redelivered task resumes from the stored particles and draws the same ones."""
    scene = write_scene(tmp_path / "papf", n_frames=FRAMES, pace=0.3, angles=True)
    config = job_config(
        "papf", {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}, "papf": {"particles": 20}}, chunk_size=6
    )
    with open_sequence(scene) as seq:
        reference = run_direct(seq, config)
    redis_pg.start_worker(queues="frames")
    trajectory = redis_pg.start_worker(queues="trajectory", beat=True)
    job_id = redis_pg.submit(scene, config)
    assert _kill_between_checkpoints(redis_pg, job_id, trajectory), (
        "the trajectory stage was not seen between checkpoints"
    )
    status = redis_pg.wait(job_id, timeout=400)
    assert status["status"] == "done", status["error"]
    doc = redis_pg.result(job_id)
    assert comparable(doc) == comparable(reference)
    assert doc["config"]["stages"] == ["preprocess", "papf"]
    people = [p for f in doc["frames"] for p in f["people"]]
    assert people and all(p["joints"] is not None for p in people if p["error_cm"] is not None)
    assert doc["summary"]["answered"] > 0
