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
