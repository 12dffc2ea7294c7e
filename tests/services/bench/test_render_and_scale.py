"""The rendering benchmark's measure and table, and the scaling benchmark's tables."""

import pytest

from services.bench.render import rate, render_lines
from services.bench.scale import throughput_lines


def test_rate_counts_calls_per_second_after_a_warm_up_call():
    calls = []
    r = rate(calls.append, 0.01)
    assert calls[:2] == [0, 0] and calls[2:] == list(range(1, len(calls) - 1))
    assert r > 0
    with pytest.raises(ValueError, match="seconds must be positive"):
        rate(calls.append, 0.0)


def test_the_render_table_has_a_line_per_measurement():
    rows = [{"what": "perspective silhouette", "size": "640x480", "per_second": 123.45}]
    lines = render_lines(rows, 960, 2.0, 0)
    assert lines[1].split() == ["perspective", "silhouette", "640x480", "123.5"]
    assert lines[2] == "(one core, 960 triangles, 2 s per measurement, seed 0)"


def test_the_throughput_table():
    lines = throughput_lines([{"workers": 2, "wall_s": 3.0, "triplets_per_s": 4.0, "efficiency": 0.9}])
    assert lines[0].split() == ["workers", "wall", "s", "triplets/s", "efficiency"]
    assert lines[1].split() == ["2", "3.00", "4.00", "0.90"]


def test_the_scale_model_finds_where_the_single_trajectory_worker_becomes_the_limit():
    from services.bench.scale import _models

    jobs = [([2.0, 2.0], 1.0)] * 12  # 48 s of chunks and 12 s of trajectory stages in all
    model, batch, limit = _models(jobs, 0.0, [1, 2, 4, 8, 16], 12 * 50, 50)
    assert [m["wall_s"] for m in model] == [5.0, 3.0, 3.0, 3.0, 3.0]
    one = [b["wall_s"] for b in batch["one"]]
    per = [b["wall_s"] for b in batch["per_sequence"]]
    # one worker: 48 s of chunks, then the last job's trajectory stage; then the serial trajectory stages bound it
    assert one[0] == per[0] == 49.0
    # from 4 workers on, the 12 serial trajectory stages (12 s after the first chunks end) bound the submission
    assert one[2:] == [14.0, 14.0, 14.0] and per == [49.0, 25.0, 13.0, 7.0, 5.0]
    assert limit == 8
