import itertools

import pytest

from services.jobs.simulate import simulate_makespan


def brute_force_fifo(chunks, traj, overhead, workers):
    # event-by-event reference: at each step the earliest-free worker (lowest index on ties) takes the next chunk
    free = [0.0] * workers
    for c in chunks:
        k = min(range(workers), key=lambda i: (free[i], i))
        free[k] += c + overhead
    return max(free) + traj + overhead


def test_one_worker_is_the_sum():
    assert simulate_makespan([1.0, 2.0, 3.0], 0.5, 0.1, 1) == pytest.approx(6.0 + 0.3 + 0.5 + 0.1)


def test_many_workers_are_bounded_by_the_longest_chunk_and_the_serial_stage():
    assert simulate_makespan([1.0, 2.0, 3.0], 0.5, 0.0, 10) == pytest.approx(3.5)


def test_agrees_with_an_event_by_event_reference():
    for chunks in itertools.product([0.5, 1.0, 2.5], repeat=5):
        for w in (1, 2, 3, 7):
            assert simulate_makespan(chunks, 0.7, 0.05, w) == pytest.approx(brute_force_fifo(chunks, 0.7, 0.05, w))


def test_bad_arguments():
    with pytest.raises(ValueError, match="at least 1"):
        simulate_makespan([1.0], 0.0, 0.0, 0)
    with pytest.raises(ValueError, match="negative"):
        simulate_makespan([-1.0], 0.0, 0.0, 1)


def test_a_batch_of_one_job_is_that_job():
    from services.jobs.simulate import simulate_batch

    for w in (1, 2, 5):
        assert simulate_batch([([1.0, 2.0, 0.5], 0.4)], 0.1, w) == pytest.approx(
            simulate_makespan([1.0, 2.0, 0.5], 0.4, 0.1, w)
        )


def test_a_batch_keeps_many_workers_busy():
    from services.jobs.simulate import simulate_batch

    jobs = [([1.0] * 4, 0.5)] * 12  # 48 one-second chunks, 12 trajectory stages of 0.5 s
    assert simulate_batch(jobs, 0.0, 1) == pytest.approx(48.5)
    assert simulate_batch(jobs, 0.0, 48) == pytest.approx(1.0 + 12 * 0.5)  # the trajectory worker is the bottleneck
    assert simulate_batch(jobs, 0.0, 48, trajectory_workers=12) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="at least 1"):
        simulate_batch(jobs, 0.0, 0)
