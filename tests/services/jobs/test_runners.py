"""The stage runners called directly (as the tasks call them), on SQLite: the trajectory stage overlaps
stage 1, going on with the frames whose chunks are done, and gives the result of the undisturbed run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from services.io.sequence import open_sequence
from services.jobs import runners
from services.jobs.configure import library_ref
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.pipeline.config import PipelineConfig, job_config
from services.pipeline.run import run_direct
from services.settings import Settings
from tests.helpers.scenes import write_scene
from tests.services.jobs.conftest import Deployment, comparable


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene(tmp_path_factory.mktemp("scene") / "seq", n_frames=12, people=1, seed=5)


@pytest.mark.parametrize("name", ["single", "s-det-pred"])
def test_the_trajectory_stage_goes_on_as_chunks_finish(tmp_path, scene, name, request):
    overrides = {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}}
    library = None
    if name != "single":
        library = request.getfixturevalue("tiny_library_path")
        overrides |= {"verify": {"max_hypotheses": 40}, "temporal": {"window": 6, "n_best": 50, "predictions": 20}}
    config = job_config(name, overrides, chunk_size=4, library=None if library is None else library_ref(library))
    with open_sequence(scene) as seq:
        if library is None:
            reference = run_direct(seq, config)
        else:
            from services.hypotheses import load_library

            reference = run_direct(seq, config, library=load_library(library))
    home = tmp_path / "home"
    settings = Settings(home=home, trajectory_checkpoint_frames=5)
    settings.ensure_home()
    dep = Deployment(settings, tmp_path)
    job_id = dep.submit(scene, config)  # sends to the SQLite broker, which nobody consumes here
    # chunk 0 finishes first: the trajectory stage takes its 4 frames and stops, holding nothing
    assert runners.run_detect(settings, job_id, 0, "n@h", "d0") is True
    runners.run_trajectory(settings, job_id, "n@h", "t0")
    job = dep.job(job_id)
    assert (job.stage, job.frames_tracked, job.trajectory_node, job.status) == ("detect", 4, None, "running")
    # chunk 2 before chunk 1: nothing new for the trajectory stage in frame order
    assert runners.run_detect(settings, job_id, 2, "n@h", "d2") is False
    runners.run_trajectory(settings, job_id, "n@h", "t1")
    assert dep.job(job_id).frames_tracked == 4
    assert runners.run_detect(settings, job_id, 1, "n@h", "d1") is True  # the last chunk
    runners.run_trajectory(settings, job_id, "n@h", "t2")
    assert dep.job(job_id).status == "done"
    assert comparable(dep.result(job_id)) == comparable(reference)
    # every delivery that did work is on the timeline, in order, with the frames it processed
    with transaction(settings.database_url) as s:
        runs = repo.task_runs(s, [job_id])
        got = [(r.kind, r.chunk, r.frames, r.worker == runners.worker_name()) for r in runs]
        assert all(r.finished_at >= r.started_at and r.cpu_seconds > 0 for r in runs)
    assert got == [
        ("detect", 0, 4, True),
        ("trajectory", None, 4, True),
        ("detect", 2, 4, True),
        ("trajectory", None, 0, True),
        ("detect", 1, 4, True),
        ("trajectory", None, 8, True),
    ]


def test_chunks_are_sized_to_the_pool():
    from services.jobs.configure import pool_chunk_size

    # the 60-frame sequence on 2 cores: 4 chunks of 15 rather than 25, 25, 10
    assert pool_chunk_size(60, 2) == 15
    assert pool_chunk_size(40, 2) == 10
    assert pool_chunk_size(200, 2) == 25  # long sequences keep the default
    assert pool_chunk_size(6, 4) == 5  # never below the smallest
    with pytest.raises(ValueError, match="processes >= 1"):
        pool_chunk_size(60, 0)


def test_a_worker_warms_up_for_the_unfinished_jobs(tmp_path, scene):
    from services.preprocess import pipeline

    settings = Settings(home=tmp_path / "home")
    settings.ensure_home()
    dep = Deployment(settings, tmp_path)
    job_id = dep.submit(scene, job_config("single", {"preprocess": {"warmup_frames": 3}}, chunk_size=4))
    again = dep.submit(scene, job_config("single", {"preprocess": {"warmup_frames": 3}}, chunk_size=4))
    pipeline._LOOKUPS.clear()
    assert runners.warm_up(settings) == [job_id, again]
    # one voxel lookup for both jobs of the sequence, made here (before a pool would fork), found by the chunks
    assert len(pipeline._LOOKUPS) == 1
    lookup = next(iter(pipeline._LOOKUPS.values()))
    with open_sequence(scene) as seq:
        assert pipeline.lookup_for(seq.rig, job_config("single").preprocess) is lookup


def _three_chunk_deployment(tmp_path: Path, scene: Path) -> tuple[Settings, Deployment, PipelineConfig, dict[str, Any]]:
    """A deployment in ``tmp_path``, a configuration that cuts ``scene`` into three chunks, and its direct result."""
    config = job_config("single", {"preprocess": {"warmup_frames": 3, "seed_median_frames": 6}}, chunk_size=4)
    with open_sequence(scene) as seq:
        reference = run_direct(seq, config)
    settings = Settings(home=tmp_path / "home")
    settings.ensure_home()
    return settings, Deployment(settings, tmp_path), config, reference


def test_the_trajectory_stage_follows_the_last_running_chunk_frame_by_frame(tmp_path, scene, monkeypatch):
    """The stage takes the frames a running chunk stores as it goes, in the same delivery, and finishes the job
    when the chunk ends; with another job waiting it lets go instead (its process may be needed)."""
    import threading
    import time

    from services.persistence.models import Job

    settings, dep, config, reference = _three_chunk_deployment(tmp_path, scene)
    job_id = dep.submit(scene, config)
    assert runners.run_detect(settings, job_id, 0, "n@h", "d0") is True
    assert runners.run_detect(settings, job_id, 1, "n@h", "d1") is True
    monkeypatch.setattr(runners, "PROGRESS_SECONDS", 0.0)  # every frame stored as it is done
    following = threading.Event()
    real_wait, real_frames = repo.only_job_running_chunks, runners.detect_frames

    def waiting(s, job):
        free = real_wait(s, job)
        if free:
            following.set()
        return free

    def frames(*args, **kwargs):
        # the chunk's first frame, then the rest once the trajectory stage waits for them
        for n, obs in enumerate(real_frames(*args, **kwargs)):
            if n == 1:
                assert following.wait(60)
            yield obs

    monkeypatch.setattr(repo, "only_job_running_chunks", waiting)
    monkeypatch.setattr(runners, "detect_frames", frames)
    chunk = threading.Thread(target=runners.run_detect, args=(settings, job_id, 2, "n@h", "d2"))
    chunk.start()
    while dep.chunks(job_id)[2].status != "running":
        time.sleep(0.01)
    runners.run_trajectory(settings, job_id, "n@h", "t0")  # one delivery: to the end of the job
    chunk.join()
    assert dep.job(job_id).status == "done" and following.is_set()
    assert comparable(dep.result(job_id)) == comparable(reference)
    with transaction(settings.database_url) as s:
        runs = [r.frames for r in repo.task_runs(s, [job_id]) if r.kind == "trajectory"]
        # the frames of the two done chunks, then the running one's as they came (the wait is no task run)
        assert runs[0] >= 8 and sum(runs) == 12 and len(runs) >= 2

    # the same with another job waiting for the pool: the stage lets go after the frames stored so far
    monkeypatch.setattr(runners, "detect_frames", real_frames)
    job_id = dep.submit(scene, config)
    dep.submit(scene, config)
    assert runners.run_detect(settings, job_id, 0, "n@h", "e0") is True
    assert runners.run_detect(settings, job_id, 1, "n@h", "e1") is True
    with transaction(settings.database_url) as s:
        assert repo.start_chunk(s, job_id, 2, "w", "n@h", "e2") is not None
    following.clear()
    runners.run_trajectory(settings, job_id, "n@h", "t1")
    with transaction(settings.database_url) as s:
        job = s.get(Job, job_id)
        assert (job.status, job.frames_tracked, job.trajectory_node) == ("running", 8, None)
    assert not following.is_set()


def test_a_trajectory_process_that_takes_no_stage_one_work_follows_while_chunks_still_wait(
    tmp_path, scene, monkeypatch
):
    """On a trajectory-only worker (``dedicated``) the stage waits for the frames of chunks that no process has
    started yet; on a mixed one it lets go, since its process may be needed for them."""
    import threading

    from services.persistence.models import Job

    settings, dep, config, reference = _three_chunk_deployment(tmp_path, scene)
    job_id = dep.submit(scene, config)
    assert runners.run_detect(settings, job_id, 0, "n@h", "d0") is True
    monkeypatch.setattr(runners, "PROGRESS_SECONDS", 0.0)
    # chunks 1 and 2 wait for a process: a mixed worker's stage takes chunk 0's frames and lets go
    runners.run_trajectory(settings, job_id, "n@h", "t0")
    with transaction(settings.database_url) as s:
        job = s.get(Job, job_id)
        assert (job.status, job.frames_tracked, job.trajectory_node) == ("running", 4, None)
    # one stage-1 process runs chunks 1 and 2 one after the other while a dedicated stage follows them
    stage_one = threading.Thread(
        target=lambda: [runners.run_detect(settings, job_id, c, "n@h", f"d{c}") for c in (1, 2)]
    )
    stage_one.start()
    runners.run_trajectory(settings, job_id, "t@h", "t1", dedicated=True)  # one delivery: to the end of the job
    stage_one.join()
    assert dep.job(job_id).status == "done"
    assert comparable(dep.result(job_id)) == comparable(reference)
    with transaction(settings.database_url) as s:
        runs = [(r.worker, r.frames) for r in repo.task_runs(s, [job_id]) if r.kind == "trajectory"]
    assert sum(f for _, f in runs) == 12


def test_a_failure_reason_names_no_server_folder(tmp_path):
    settings = Settings(home=tmp_path / "home")
    stored = settings.sequences_dir / "0123abcd"
    reason = (
        f"chunk 1: FormatError: {stored}/frames/cam0/000004.png: truncated PNG; "
        f"library {settings.home}/libs/x.ptlib missing"
    )
    public = runners.public_reason(reason, settings)
    assert public == (
        "chunk 1: FormatError: frames/cam0/000004.png: truncated PNG; library $POSETRELLIS_HOME/libs/x.ptlib missing"
    )
    assert str(tmp_path) not in public
    assert runners.public_reason("no path here", settings) == "no path here"


def test_the_warm_cache_is_kept_under_home_unless_turned_off(tmp_path, monkeypatch):
    from services.io.warm_cache import ArrayCache
    from services.preprocess import pipeline

    previous = pipeline.use_store(None)
    try:
        monkeypatch.setenv("POSETRELLIS_WARM_CACHE", "0")
        assert runners.use_warm_cache(Settings(home=tmp_path)) is False
        assert pipeline.use_store(None) is None
        monkeypatch.delenv("POSETRELLIS_WARM_CACHE")
        assert runners.use_warm_cache(Settings(home=tmp_path)) is True
        store = pipeline.use_store(None)
        assert isinstance(store, ArrayCache) and store.folder == tmp_path / "cache" and len(store.salt) == 40
    finally:
        pipeline.use_store(previous)
