"""The pure parts of the hypothesis benchmark: the growth of the work with the library, the table."""

import math

import numpy as np
import pytest

from services.bench.hypotheses import PAPER_EXEMPLARS, log_log_slope, scaling_figures, table_lines
from services.hypotheses import HypothesisConfig


def test_the_log_log_slope_recovers_a_power_law():
    x = [100.0, 1000.0, 10000.0]
    assert log_log_slope(x, [3 * v**0.4 for v in x]) == pytest.approx(0.4)
    assert log_log_slope([100.0], [5.0]) is None
    assert log_log_slope([100.0, 100.0], [5.0, 6.0]) is None


def _row(preset, exemplars, nodes):
    return {
        "preset": preset,
        "poses": 1000,
        "exemplars_per_set": [exemplars, exemplars],
        "nodes_visited_per_view": nodes,
        "within_10cm": 0.5,
        "within_15cm": 0.75,
        "best_candidate_error_m": 0.12,
        "oracle_error_m": math.nan,
        "candidates_per_person": 300.0,
        "ms_match_per_view": 1.0,
        "ms_per_view": 2.0,
        "ms_per_triplet_cpu": 6.0,
    }


def test_scaling_is_extrapolated_to_the_papers_library_along_the_fitted_line():
    rows = [_row("small", 100, 10.0), _row("large", 10000, 100.0), _row("none", 500, None)]
    s = scaling_figures(rows)
    assert s["exemplars_per_set"] == [100.0, 10000.0] and s["log_log_slope"] == pytest.approx(0.5)
    assert s["paper_exemplars_per_set"] == PAPER_EXEMPLARS / 2
    assert s["paper_nodes_visited_extrapolated"] == pytest.approx(np.sqrt(PAPER_EXEMPLARS / 2))
    assert "paper_exemplars_per_set" not in scaling_figures(rows[:1])


def test_the_table_prints_a_row_per_library_and_the_growth():
    rows = [_row("small", 100, 10.0), _row("large", 10000, 100.0)]
    lines = table_lines(rows, scaling_figures(rows), HypothesisConfig(), "4 frames, ROIs from truth")
    assert lines[0].startswith("hypothesis generation, 4 frames, ROIs from truth, N_i = ")
    assert lines[2].split() == ["small", "1,000", "200", "0.500", "0.750", "12.0", "-", "300", "10", "1.0", "2.0", "6"]
    assert lines[4].startswith("nodes visited grow as (exemplars per set)^0.50 (sub-linear)")
