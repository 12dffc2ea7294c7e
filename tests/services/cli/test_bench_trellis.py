"""``posetrellis bench trellis`` on a small trellis."""

from __future__ import annotations

import json

from services.cli import main


def test_bench_trellis_prints_and_writes_the_figures(tmp_path, capsys):
    out = tmp_path / "t.json"
    argv = ["bench", "trellis", "--n-best", "20,3", "--detections", "12", "--predictions", "8", "--frames", "6"]
    assert main([*argv, "--window", "4", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "20 nodes per frame (12 detections + 8 predictions), window 4, 5 timed frames" in text
    doc = json.loads(out.read_text())
    assert [r["n_best"] for r in doc["rows"]] == [20, 3]
    assert all(r["nodes"] == 20 and r["frames"] == 5 and r["step_wall_ms"] > 0 for r in doc["rows"])


def test_bench_trellis_refuses_a_bad_setting(capsys):
    assert main(["bench", "trellis", "--n-best", "5,x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--n-best must be comma-separated whole numbers" in err[0]
