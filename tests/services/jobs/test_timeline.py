"""The pool's timeline: busy and idle time per process, from task runs."""

from __future__ import annotations

import pytest

from services.jobs.timeline import Span, contention_line, process_use, timeline_document, use_lines


def span(worker: str, start: float, end: float, cpu: float | None = None, kind: str = "detect") -> Span:
    return Span(worker, kind, 1, 0, start, end, end - start if cpu is None else cpu, 10)


def test_busy_idle_and_gaps_per_process():
    runs = [span("a", 1.0, 4.0, cpu=1.5), span("a", 4.02, 6.0), span("b", 0.0, 2.0), span("b", 5.0, 9.0)]
    a, b = process_use(runs, 0.0, 10.0)
    assert (a.worker, a.tasks, b.worker, b.tasks) == ("a", 2, "b", 2)
    assert a.busy_s == pytest.approx(4.98) and a.idle_s == pytest.approx(5.02)
    # the 0.02 s between a's two tasks is idle but too short to list
    assert a.gaps == ((0.0, 1.0), (6.0, 10.0))
    assert a.cpu_s == pytest.approx(1.5 + 1.98)
    assert b.busy_s == pytest.approx(6.0) and b.gaps == ((2.0, 5.0), (9.0, 10.0))


def test_the_window_clips_spans_and_unused_processes_are_wholly_idle():
    runs = [span("a", -2.0, 2.0, cpu=2.0), span("a", 8.0, 12.0)]
    a, unused = process_use(runs, 0.0, 10.0, processes=2)
    # half of each span lies in the window, and so half of its CPU
    assert a.busy_s == pytest.approx(4.0) and a.cpu_s == pytest.approx(1.0 + 2.0)
    assert a.gaps == ((2.0, 8.0),)
    assert (unused.worker, unused.tasks, unused.busy_s, unused.idle_s) == ("idle-1", 0, 0.0, 10.0)
    assert unused.gaps == ((0.0, 10.0),)


def test_overlapping_tasks_of_one_process_and_a_backwards_window_are_refused():
    with pytest.raises(ValueError, match="ran two tasks at once"):
        process_use([span("a", 0.0, 3.0), span("a", 2.0, 4.0)], 0.0, 5.0)
    with pytest.raises(ValueError, match="ends"):
        process_use([], 5.0, 1.0)


def test_lines_and_document():
    runs = [span("a", 0.0, 5.0, cpu=2.5), span("a", 7.0, 10.0)]
    uses = process_use(runs, 0.0, 10.0)
    (line,) = use_lines(uses, 10.0)
    assert line.startswith("  a: 2 task(s), busy 80 % of 10.0 s (CPU 69 % of that), idle 2.00 s in 1 gap(s)")
    assert line.endswith("longest 2.00 s at 5.0")
    doc = timeline_document(runs, uses, {"enqueued": 0.0, "done": 10.0})
    assert doc["marks"] == {"enqueued": 0.0, "done": 10.0}
    assert [s["start"] for s in doc["spans"]] == [0.0, 7.0] and doc["use"][0]["gaps"] == [[5.0, 7.0]]


def test_a_contended_measurement_says_so():
    free = process_use([span("a", 0.0, 4.0, cpu=3.8), span("b", 0.0, 4.0, cpu=3.6)], 0.0, 4.0)
    shared = process_use([span("a", 0.0, 4.0, cpu=1.8), span("b", 0.0, 4.0, cpu=2.0)], 0.0, 4.0)
    assert contention_line(free) is None and contention_line(process_use([], 0.0, 1.0)) is None
    assert "got 48 % of a core each" in (contention_line(shared) or "")
