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
            "1,2",
            "--chunk-size",
            "2",
            "--simulate",
            "1,4",
            "--batch",
            "3",
            "--json",
            str(out),
            "--timeline",
            str(tmp_path / "timeline.json"),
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
    assert [r["workers"] for r in doc["measured"]] == [1, 2]
    assert row["workers"] == 1 and row["tasks"] == 9 and row["cpu_s"] > 0 and 0 < row["occupancy"] <= 1.5
    assert [m["workers"] for m in doc["model"]] == [1, 4]
    # each measurement's timeline: every task of the submission on one of its processes, within its wall time
    timelines = json.loads((tmp_path / "timeline.json").read_text())["timelines"]
    assert [t["workers"] for t in timelines] == [1, 2] and timelines == doc["timelines"]
    for t, row in zip(timelines, doc["measured"], strict=True):
        assert len(t["spans"]) >= 9 and len({s["worker"] for s in t["spans"]}) <= t["workers"] == len(t["use"])
        assert all(0 <= s["start"] <= s["end"] <= t["wall_s"] == row["wall_s"] for s in t["spans"])
        assert sorted({(s["job_id"], s["chunk"]) for s in t["spans"] if s["kind"] == "detect"}) == sorted(
            {(j, c) for j in {s["job_id"] for s in t["spans"]} for c in (0, 1)}
        )
    assert "where each process's time went" in text
    one, per = doc["batch_model"]["one"], doc["batch_model"]["per_sequence"]
    assert one[1]["triplets_per_s"] >= one[0]["triplets_per_s"] and per[1]["wall_s"] <= one[1]["wall_s"]


def test_bench_scale_refuses_bad_arguments(tmp_path, capsys):
    assert main(["bench", "scale", "--data", str(tmp_path / "nope")]) == 2
    assert "no such file or directory" in capsys.readouterr().err
    assert main(["bench", "scale", "--data", str(tmp_path), "--workers", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err
    assert main(["bench", "scale", "--data", str(tmp_path)]) == 2
    assert "holds no sequence" in capsys.readouterr().err
