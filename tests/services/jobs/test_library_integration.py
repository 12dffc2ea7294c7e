"""Exemplar library builds through real Celery worker processes on the real Redis of this machine.

Each test compares the distributed library with the local build of the same parameters (content hash).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.hypotheses.build import build_in_memory, plan_build, shard_name
from services.hypotheses.library import LibraryParams, preset
from services.hypotheses.shards import node_path, shard_dir
from services.io.library import read_header
from services.jobs.library import BuildFailed, build_distributed
from tests.services.jobs.conftest import REPO

pytestmark = pytest.mark.integration


def tree_params() -> LibraryParams:
    """The tiny preset in 39 shards of 100 poses, merged by a tree of groups of 3 (13, then 5, then 2 groups)."""
    d = preset("tiny").to_dict()
    d.update(shard_poses=100, merge_fanout=3, n_train=100, n_validate=0)
    return LibraryParams.from_dict(d)


def test_the_tiny_library_through_one_worker_equals_the_local_build(redis_pg, tmp_path):
    redis_pg.start_worker(queues="library")
    params = preset("tiny")
    stages: list[tuple[str, int, int]] = []
    done = build_distributed(
        redis_pg.settings,
        params,
        tmp_path / "tiny.ptlib",
        app=redis_pg.app,
        progress=False,
        timeout=240,
        on_stage=lambda *a: stages.append(a),
    )
    assert done.content_hash == build_in_memory(params).content_hash
    assert stages == [("library shards", 2, 2)] and done.shards_submitted == 2 and done.merge_groups_total == 0
    header = read_header(tmp_path / "tiny.ptlib")
    assert header["build"]["mode"] == "celery" and header["build"]["merged_by"]
    assert not shard_dir(tmp_path / "tiny.ptlib", params).exists()


def test_an_interrupted_distributed_build_resumes_with_only_the_missing_units(redis_pg, tmp_path):
    params = tree_params()
    plan = plan_build(params, 3864)
    assert len(plan.shards) == 39 and [len(level) for level in plan.levels] == [13, 5, 2]
    (tmp_path / "params.json").write_text(json.dumps(params.to_dict()))
    out = tmp_path / "lib.ptlib"
    folder = shard_dir(out, params)
    worker = redis_pg.start_worker(queues="library")
    cmd = [sys.executable, "-m", "services.cli", "library", "build", "--preset", "tiny"]
    cmd += ["--params", str(tmp_path / "params.json"), "--out", str(out), "--distributed", "--no-progress"]
    client = subprocess.Popen(cmd, env=redis_pg.env(), cwd=REPO, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list(folder.glob("shard-*.npz"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    # the worker (its main and pool processes) and the client die mid-build
    os.killpg(worker.pid, signal.SIGKILL)
    os.killpg(client.pid, signal.SIGKILL)
    worker.wait()
    client.wait()
    import redis

    redis.Redis.from_url(redis_pg.settings.broker_url).flushdb()  # and the queued messages are lost
    present = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in folder.glob("*.npz")}
    shards_present = sum(n.startswith("shard-") for n in present)
    assert 3 <= shards_present < 39, "the build was not interrupted mid-way"
    assert not out.exists()
    # started again, with two workers
    redis_pg.start_worker(queues="library")
    redis_pg.start_worker(queues="library")
    done = build_distributed(
        redis_pg.settings, params, out, app=redis_pg.app, progress=False, keep_shards=True, timeout=300
    )
    assert done.shards_submitted == 39 - shards_present
    assert done.merge_groups_submitted == 20 - (len(present) - shards_present)
    # nothing that was there was built again
    assert {n: (p.stat().st_ino, p.stat().st_mtime_ns) for n in present for p in [folder / n]} == present
    assert all(node_path(folder, shard_name(s.index)).exists() for s in plan.shards)
    assert done.content_hash == build_in_memory(params).content_hash
    # a further run has nothing left to build but the final merge
    again = build_distributed(redis_pg.settings, params, out, app=redis_pg.app, progress=False, timeout=120)
    assert (again.shards_submitted, again.merge_groups_submitted) == (0, 0)
    assert again.content_hash == done.content_hash and not folder.exists()


def test_a_unit_that_fails_on_a_worker_ends_the_build_with_its_reason(redis_pg, tmp_path):
    params = preset("tiny")
    out = tmp_path / "tiny.ptlib"
    folder = shard_dir(out, params)
    folder.mkdir(parents=True)
    # a directory where shard 1's file belongs: the worker cannot write it
    (folder / "shard-00001.npz").mkdir()
    redis_pg.start_worker(queues="library")
    with pytest.raises(BuildFailed, match=r"shard-00001 failed on a worker: \w+Error"):
        build_distributed(redis_pg.settings, params, out, app=redis_pg.app, progress=False, timeout=120)
    assert node_path(folder, shard_name(0)).exists() and not out.exists()


def test_the_worker_command_accepts_the_library_queue():
    from services.cli.jobs import worker_command

    cmd = worker_command("library", 2)
    assert cmd[cmd.index("--queues") + 1] == "library"
    assert Path(cmd[0]).name.startswith("python")
