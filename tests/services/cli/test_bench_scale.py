import json

import pytest

from services.cli import main
from tests.helpers.scenes import write_scene


@pytest.mark.integration
def test_bench_scale_prints_measured_and_modelled_throughput(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("POSETRELLIS_HOME", raising=False)
    monkeypatch.delenv("POSETRELLIS_BROKER_URL", raising=False)
    monkeypatch.delenv("POSETRELLIS_DATABASE_URL", raising=False)
    write_scene(tmp_path / "data" / "seq", n_frames=4)
    out = tmp_path / "scale.json"
    code = main(
        [
            "bench",
            "scale",
            "--data",
            str(tmp_path / "data"),
            "--workers",
            "1",
            "--chunk-size",
            "2",
            "--simulate",
            "1,4",
            "--batch",
            "3",
            "--json",
            str(out),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "direct (no queue" in text and "queue overhead" in text and "submission of 3 jobs" in text
    assert "single trajectory worker is the limit" in text and "CPU s" in text
    doc = json.loads(out.read_text())
    # a submission of 3 jobs on the one sequence: 12 triplets, 2 chunks and a trajectory task each
    assert doc["frames"] == 12 and doc["batch"] == 3
    row = doc["measured"][0]
    assert row["workers"] == 1 and row["tasks"] == 9 and row["cpu_s"] > 0 and 0 < row["occupancy"] <= 1.5
    assert [m["workers"] for m in doc["model"]] == [1, 4]
    one, per = doc["batch_model"]["one"], doc["batch_model"]["per_sequence"]
    assert one[1]["triplets_per_s"] >= one[0]["triplets_per_s"] and per[1]["wall_s"] <= one[1]["wall_s"]


def test_bench_scale_refuses_bad_arguments(tmp_path, capsys):
    assert main(["bench", "scale", "--data", str(tmp_path / "nope")]) == 2
    assert "no such file or directory" in capsys.readouterr().err
    assert main(["bench", "scale", "--data", str(tmp_path), "--workers", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err
    assert main(["bench", "scale", "--data", str(tmp_path)]) == 2
    assert "holds no sequence" in capsys.readouterr().err
