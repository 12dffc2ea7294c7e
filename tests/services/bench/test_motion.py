"""The motion benchmark measures each piece and prints a line per measurement."""

import pytest

from services.bench.motion import bench_motion
from services.cli import main


def test_bench_motion_reports_each_measurement(tmp_path, capsys):
    report = bench_motion(seconds=0.01, sizes=(3, 7))
    rows = report.document["rows"]
    assert [r["size"] for r in rows] == ["3x3", "7x7", "200", "50 frames"]
    assert all(r["ms"] > 0 for r in rows) and len(report.lines) == len(rows) + 2
    assert main(["bench", "motion", "--sizes", "4", "--seconds", "0.01", "--json", str(tmp_path / "m.json")]) == 0
    assert "transition_log_prob" in capsys.readouterr().out and (tmp_path / "m.json").exists()
    assert main(["bench", "motion", "--sizes", "0"]) == 2
    with pytest.raises(ValueError, match="sizes must be positive"):
        bench_motion(sizes=())
