"""The pure parts of the verification benchmark: the summary and its table."""

import pytest

from services.bench.verify import summarize_rows, table_lines


def _row(seq, top1, exh, agree):
    return {
        "sequence": seq,
        "matching_top1_cm": 20.0,
        "exhaustive_top1_cm": exh,
        "top1_cm": top1,
        "top10_cm": 8.0,
        "oracle_cm": 5.0,
        "agree": agree,
        "evaluated": 40,
        "hypotheses": 100,
        "views": 3,
    }


def test_the_summary_averages_per_sequence_and_over_all():
    rows = [_row("a", 9.0, 9.0, True), _row("a", 15.0, 11.0, False), _row("b", 6.0, 6.0, True)]
    s = summarize_rows(rows, {"clustered": 1.0, "exhaustive": 2.0}, {"clustered": 120, "exhaustive": 300})
    assert s["all"]["n"] == 3 and s["all"]["top1_cm"] == pytest.approx(10.0)
    assert s["all"]["top1_within_10cm"] == pytest.approx(2 / 3)
    assert s["sequences"]["a"]["agreement"] == 0.5 and s["sequences"]["b"]["n"] == 1
    assert s["verifications_per_s"] == 150.0 and s["speedup"] == 2.5 and s["cpu_speedup"] == 2.0
    lines = table_lines(s, "abc", 3, 2, "data/", {"cluster": True})
    assert lines[0] == "bench verify: library abc, 3 person-frames of 2 sequence(s) (data/)"
    assert lines[1] == '  verify config: {"cluster": true}'
    assert [line.split()[0] for line in lines[3:6]] == ["a", "b", "all"]
    assert "speed-up 2.50x in evaluations" in lines[6] and "top-1 +1.3 cm" in lines[6]
