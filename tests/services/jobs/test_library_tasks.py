"""The library tasks called directly (no broker): what they write, and how a failure reaches the client."""

from __future__ import annotations

import pytest

from services.hypotheses.build import make_grid, shard_name
from services.hypotheses.shards import node_path, prepare_folder
from services.jobs import library
from tests.services.hypotheses.conftest import micro_params


def test_the_shard_task_writes_its_shard_once(tmp_path):
    from workers.tasks import library_shard

    params = micro_params()
    folder = tmp_path / "shards"
    prepare_folder(params, folder, make_grid(params).n_poses)
    assert library_shard(str(folder), 4) == 4
    path = node_path(folder, shard_name(4))
    stamp = path.stat().st_mtime_ns
    assert library_shard(str(folder), 4) == 4  # delivered again: nothing changes
    assert path.stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match=r"shard index must be in 0\.\.5"):
        library_shard(str(folder), 6)


def test_a_failed_unit_leaves_its_reason_for_the_client(tmp_path):
    from workers.tasks import library_merge_group

    folder = tmp_path / "shards"
    folder.mkdir()
    library_merge_group.on_failure(ValueError("no such group"), "id", [str(folder), 3], {}, None)
    assert library.failure_path(folder, "group", 3).read_text() == "ValueError: no such group"
    unit = library._Unit("group", 3, "merge-e00-l1-00003")
    with pytest.raises(library.BuildFailed, match="merge-e00-l1-00003 failed on a worker: ValueError: no such group"):
        library._check_failed(folder, [unit])


def test_distributed_builds_refuse_local_workers(tmp_path, capsys):
    from services.cli import main

    assert (
        main(["library", "build", "--preset", "tiny", "--out", str(tmp_path / "x"), "--distributed", "--workers", "2"])
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--workers is for local builds" in err[0]
