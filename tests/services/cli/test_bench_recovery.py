import json

import pytest

from services.cli import main
from tests.helpers.scenes import write_scene


@pytest.mark.integration
def test_bench_recovery_kills_a_worker_and_the_job_still_gives_the_undisturbed_result(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("POSETRELLIS_HOME", raising=False)
    monkeypatch.delenv("POSETRELLIS_BROKER_URL", raising=False)
    monkeypatch.delenv("POSETRELLIS_DATABASE_URL", raising=False)
    # short liveness times, for the workers too (they read the environment)
    monkeypatch.setenv("POSETRELLIS_HEARTBEAT_SECONDS", "0.5")
    monkeypatch.setenv("POSETRELLIS_WORKER_DEAD_SECONDS", "2")
    seq = write_scene(tmp_path / "seq", n_frames=8)
    out = tmp_path / "recovery.json"
    args = ["bench", "recovery", "--data", str(seq), "--chunk-size", "2", "--processes", "1", "--kill-after", "0"]
    assert main([*args, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "worker killed whole at" in text and "identical results: yes" in text
    doc = json.loads(out.read_text())
    assert doc["identical"] is True and doc["worker_dead_s"] == 2.0 and doc["heartbeat_s"] == 0.5
    assert len(doc["undisturbed_s"]) == 2 and doc["killed_done_s"] > doc["killed_at_s"] > 0
    assert all(0 <= c < 4 for c in doc["held_chunks"])


def test_bench_recovery_refuses_bad_arguments(tmp_path, capsys):
    seq = write_scene(tmp_path / "seq", n_frames=4)
    assert main(["bench", "recovery", "--data", str(tmp_path / "nope")]) == 2
    assert "no such file or directory" in capsys.readouterr().err
    assert main(["bench", "recovery", "--data", str(seq), "--processes", "0"]) == 2
    assert "must be at least 1" in capsys.readouterr().err
    write_scene(tmp_path / "two" / "a", n_frames=2)
    write_scene(tmp_path / "two" / "b", n_frames=2)
    assert main(["bench", "recovery", "--data", str(tmp_path / "two")]) == 2
    assert "holds 2 sequences; name one" in capsys.readouterr().err
    # one chunk: nothing would be held when the worker is killed
    assert main(["bench", "recovery", "--data", str(seq), "--chunk-size", "10"]) == 2
    assert "need two or more" in capsys.readouterr().err
