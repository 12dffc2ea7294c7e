import time
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select, text, update

from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import ApiToken, FrameResult, Job, JobChunk, Worker, utcnow
from services.persistence.schema import upgrade_database
from services.persistence.storage import StoredSequence
from services.pipeline.records import FrameObservation, PersonAnswer, Pose3D
from tests.helpers.servers import fresh_pg_database


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'db.sqlite'}"
        upgrade_database(url)
        yield url
    else:
        with fresh_pg_database() as url:
            upgrade_database(url)
            yield url


def stored(h="a" * 64):
    return StoredSequence(h, Path("/nonexistent") / h, "seq", ["c0", "c1"], 20, tuple(range(20)), 20.0, True, 123)


def empty_frames(lo, hi):
    return [FrameObservation(index=i, people=(), timings_ms={}, seconds=0.0) for i in range(lo, hi)]


def make_job(s, chunks=((0, 9), (10, 19))):
    rec = repo.get_or_create_sequence(s, stored())
    return repo.create_job(s, rec, "single", {"name": "single"}, list(chunks), 20)


def test_sequences_are_deduplicated_by_content(db_url):
    with transaction(db_url) as s:
        a = repo.get_or_create_sequence(s, stored())
        b = repo.get_or_create_sequence(s, stored())
        c = repo.get_or_create_sequence(s, stored("b" * 64))
        assert a.id == b.id != c.id
        assert [x.id for x in repo.list_sequences(s)] == [c.id, a.id]


def test_results_are_upserted_by_job_frame_and_person(db_url):
    with transaction(db_url) as s:
        job = make_job(s)
        repo.upsert_answers(s, job.id, [answer(0, [0, 0, 1], 5.0), answer(1, [0, 0, 1], 5.0)])
    with transaction(db_url) as s:
        repo.upsert_answers(s, job.id, [answer(0, [1, 1, 1], 7.5)])
    with transaction(db_url) as s:
        rows = repo.answers(s, job.id)
        assert [(a.frame_index, a.person_id, a.online.error_cm, a.online.root.tolist()) for a in rows] == [
            (3, 0, 7.5, [1.0, 1.0, 1.0]),
            (3, 1, 5.0, [0.0, 0.0, 1.0]),
        ]
        assert s.scalar(select(FrameResult.id).where(FrameResult.person_id == 1)) is not None


def answer(person, root, error, frame=3, smoothed=None):
    return PersonAnswer(
        frame_index=frame,
        person_id=person,
        online=Pose3D(np.asarray(root, dtype=float), None, None, error),
        smoothed=smoothed,
        root_error_cm=1.0,
        log_likelihood=None,
        candidate_count=2,
        seconds=0.1,
    )


def test_answers_round_trip_through_their_rows(db_url):
    rng = np.random.default_rng(0)
    full = PersonAnswer(
        frame_index=7,
        person_id=2,
        online=Pose3D(rng.normal(size=3), rng.normal(size=13), rng.normal(size=(8, 3)), 12.25),
        smoothed=Pose3D(rng.normal(size=3), rng.normal(size=13), rng.normal(size=(8, 3)), 3.5),
        root_error_cm=4.0,
        log_likelihood=-12.5,
        candidate_count=301,
        seconds=0.25,
    )
    bare = answer(0, [0.1, 0.2, 1.1], None, frame=8)
    with transaction(db_url) as s:
        job = make_job(s)
        repo.upsert_answers(s, job.id, [full, bare])
    with transaction(db_url) as s:
        a, b = repo.answers(s, job.id)
    for x, y in ((a.online, full.online), (a.smoothed, full.smoothed)):
        assert np.array_equal(x.root, y.root) and np.array_equal(x.angles, y.angles)
        assert np.array_equal(x.joints, y.joints) and x.error_cm == y.error_cm
    assert (a.frame_index, a.person_id, a.root_error_cm, a.log_likelihood, a.candidate_count, a.seconds) == (
        7,
        2,
        4.0,
        -12.5,
        301,
        0.25,
    )
    assert b.smoothed is None and b.online.angles is None and b.online.joints is None and b.online.error_cm is None
    assert b.online.root.tolist() == [0.1, 0.2, 1.1]


def test_the_last_chunk_triggers_the_trajectory_exactly_once(db_url):
    with transaction(db_url) as s:
        job = make_job(s)
        job_id = job.id
    with transaction(db_url) as s:
        assert repo.start_chunk(s, job_id, 0, "w1") is not None
        repo.upsert_observations(s, job_id, empty_frames(0, 10))
        assert repo.finish_chunk(s, job_id, 0, 1.0) is False
        assert s.get(Job, job_id).status == "running"
    with transaction(db_url) as s:
        assert repo.finish_chunk(s, job_id, 0, 1.0) is False  # a duplicate delivery
        assert repo.start_chunk(s, job_id, 0, "w2") is None  # done chunks are not redone
        repo.upsert_observations(s, job_id, empty_frames(10, 20))
        assert repo.finish_chunk(s, job_id, 1, 1.0) is True
    with transaction(db_url) as s:
        assert repo.finish_chunk(s, job_id, 1, 1.0) is False
        job = s.get(Job, job_id)
        assert (job.stage, job.frames_detected) == ("trajectory", 20)


@pytest.mark.integration
def test_two_chunks_finishing_at_once_count_every_frame():
    """On PostgreSQL (read committed) the second finisher must count the first one's frames.

    The interleaving is forced, not hoped for: the first transaction finishes its chunk and stays open
    until the second one is seen waiting for a lock that the first holds; only then does the first commit.
    """
    import threading

    with fresh_pg_database() as url:
        upgrade_database(url)
        with transaction(url) as s:
            job_id = make_job(s).id
        results: dict[str, bool] = {}
        errors: list[BaseException] = []

        def second() -> None:
            try:
                with transaction(url) as s:
                    repo.upsert_observations(s, job_id, empty_frames(10, 20))
                    results["second"] = repo.finish_chunk(s, job_id, 1, 1.0)
            except BaseException as exc:  # reported by the main thread
                errors.append(exc)

        def second_waits_for(first_pid: int) -> bool:
            with transaction(url) as watch:
                blocked = watch.scalar(
                    text("SELECT count(*) FROM pg_stat_activity WHERE :pid = ANY(pg_blocking_pids(pid))"),
                    {"pid": first_pid},
                )
            return bool(blocked)

        with transaction(url) as s:
            first_pid = s.scalar(text("SELECT pg_backend_pid()"))
            repo.upsert_observations(s, job_id, empty_frames(0, 10))
            results["first"] = repo.finish_chunk(s, job_id, 0, 1.0)
            other = threading.Thread(target=second)
            other.start()
            deadline = time.monotonic() + 30
            while other.is_alive() and not second_waits_for(first_pid):
                assert time.monotonic() < deadline, "the second transaction never reached the job row"
                time.sleep(0.01)
            assert other.is_alive(), "the second transaction finished while the first one was still open"
        other.join(timeout=30)
        assert not other.is_alive() and not errors, errors
        with transaction(url) as s:
            job = s.get(Job, job_id)
            assert (job.stage, job.frames_detected) == ("trajectory", 20)
        assert results == {"first": False, "second": True}


def test_failing_a_job_keeps_the_reason_and_finished_jobs_stay_finished(db_url):
    with transaction(db_url) as s:
        a, b = make_job(s), make_job(s)
        repo.fail_job(s, a.id, "frames 0-9: cannot decode image")
        repo.finish_job(s, b.id, {"mean_error_cm": 1.0}, {})
        repo.fail_job(s, b.id, "late failure")
    with transaction(db_url) as s:
        a, b = s.get(Job, a.id), s.get(Job, b.id)
        assert (a.status, a.error) == ("failed", "frames 0-9: cannot decode image")
        assert all(c.status == "failed" for c in repo.chunks_of(s, a.id))
        assert (b.status, b.error, b.summary) == ("done", None, {"mean_error_cm": 1.0})


def test_lost_work_is_queued_chunks_nobody_started(db_url):
    with transaction(db_url) as s:
        job = make_job(s)
        repo.mark_chunks_queued(s, job.id, [0, 1])
    hour = timedelta(seconds=3600)
    with transaction(db_url) as s:
        assert repo.take_lost_work(s, hour, hour) == ([], [])
        other = make_job(s, chunks=((0, 19),)).id
        repo.start_chunk(s, other, 0, "host:1")
        s.execute(update(JobChunk).where(JobChunk.job_id == job.id).values(enqueued_at=utcnow() - 2 * hour))
    minute = timedelta(seconds=60)
    with transaction(db_url) as s:
        # a chunk started within the stall time: the queue is being served, waiting chunks are not lost
        assert repo.take_lost_work(s, minute, hour) == ([], [])
        s.execute(
            update(JobChunk).where(JobChunk.job_id == other).values(status="done", started_at=utcnow() - 2 * hour)
        )
        assert repo.take_lost_work(s, minute, hour) == ([(job.id, 0), (job.id, 1)], [])
    with transaction(db_url) as s:
        # taken means queued again just now: a second reconciler does not send it too
        assert repo.take_lost_work(s, timedelta(seconds=60), hour) == ([], [])


def set_last_seen(s, name, seconds_ago):
    s.execute(update(Worker).where(Worker.name == name).values(last_seen=utcnow() - timedelta(seconds=seconds_ago)))


def test_a_chunk_held_by_a_live_worker_is_never_sent_again_and_one_held_by_a_dead_one_is(db_url):
    dead_after, never = timedelta(seconds=15), timedelta(seconds=-1)
    with transaction(db_url) as s:
        job_id = make_job(s).id
        repo.mark_chunks_queued(s, job_id, [0, 1])
        repo.heartbeat(s, "a@host", "host", 11, "frames")
        repo.heartbeat(s, "b@host", "host", 12, "frames")
    with transaction(db_url) as s:
        assert repo.start_chunk(s, job_id, 0, "host:21", "a@host", "task-0", dead_after) is not None
        assert repo.start_chunk(s, job_id, 1, "host:22", "b@host", "task-1", dead_after) is not None
        # started an hour ago: running long is no sign of loss
        s.execute(update(JobChunk).values(started_at=utcnow() - timedelta(seconds=3600)))
    with transaction(db_url) as s:
        assert repo.take_lost_work(s, never, dead_after) == ([], [])
        # a duplicate delivery finds the chunk held and does nothing; the same delivery again takes it back
        assert repo.start_chunk(s, job_id, 0, "host:23", "b@host", "task-0b", dead_after) is None
        assert repo.start_chunk(s, job_id, 0, "host:24", "a@host", "task-0", dead_after) is not None
        s.execute(update(JobChunk).values(started_at=utcnow() - timedelta(seconds=3600)))
        set_last_seen(s, "a@host", 16)  # a@host was killed whole
    with transaction(db_url) as s:
        assert repo.take_lost_work(s, timedelta(seconds=3600), dead_after) == ([(job_id, 0)], [])
        assert repo.take_lost_work(s, timedelta(seconds=3600), dead_after) == ([], [])
        row = s.get(JobChunk, (job_id, 0))
        assert (row.status, row.node, row.task_id, row.attempts) == ("queued", None, None, 2)
        assert [w.name for w in repo.live_workers(s, dead_after)] == ["b@host"]
    with transaction(db_url) as s:
        # the dead worker's message, redelivered late by the broker, finds the chunk held by the new delivery
        assert repo.start_chunk(s, job_id, 0, "host:22", "b@host", "task-0c", dead_after) is not None
        assert repo.start_chunk(s, job_id, 0, "host:22", "b@host", "task-0", dead_after) is None


def test_a_trajectory_stage_is_held_like_a_chunk(db_url):
    dead_after = timedelta(seconds=15)
    with transaction(db_url) as s:
        job_id = make_job(s, chunks=((0, 19),)).id
        repo.heartbeat(s, "a@host", "host", 11, "trajectory")
        # during stage 1 too (it overlaps stage 1), one delivery at a time, until it lets go
        assert repo.claim_trajectory(s, job_id, "a@host", "t0", dead_after) is True
        assert repo.claim_trajectory(s, job_id, "a@host", "t1", dead_after) is False
        repo.release_trajectory(s, job_id, "t0")
        s.execute(update(Job).where(Job.id == job_id).values(stage="trajectory"))
        s.execute(update(JobChunk).values(status="done"))
        assert repo.claim_trajectory(s, job_id, "a@host", "t1", dead_after) is True
        assert repo.claim_trajectory(s, job_id, "b@host", "t2", dead_after) is False
        s.execute(update(Job).values(heartbeat_at=utcnow() - timedelta(seconds=3600)))
    with transaction(db_url) as s:
        assert repo.take_lost_work(s, timedelta(seconds=-1), dead_after) == ([], [])
        set_last_seen(s, "a@host", 20)
    with transaction(db_url) as s:
        assert repo.take_lost_work(s, timedelta(seconds=3600), dead_after) == ([], [job_id])
        assert repo.claim_trajectory(s, job_id, "b@host", "t2", dead_after) is True
        repo.forget_worker(s, "a@host")
        assert repo.forget_silent_workers(s, timedelta(seconds=-1)) == 0
        assert repo.live_workers(s, dead_after) == []


def test_tokens_are_stored_hashed_and_resolve_to_their_user(db_url):
    with transaction(db_url) as s:
        _, token = repo.create_user(s, "ada")
        assert token.startswith("pt_") and len(token) > 30
        stored_hashes = list(s.scalars(select(ApiToken.token_hash)))
        assert token not in stored_hashes and repo.hash_token(token) in stored_hashes
        assert repo.user_for_token(s, token).name == "ada"
        assert repo.user_for_token(s, token + "x") is None
        with pytest.raises(ValueError, match="exists already"):
            repo.create_user(s, "ada")
        with pytest.raises(ValueError, match="1 to 100 characters"):
            repo.create_user(s, " ")


def test_frames_a_running_chunk_stores_as_it_goes_count_once_it_is_done(db_url):
    with transaction(db_url) as s:
        job_id = make_job(s).id
        assert repo.start_chunk(s, job_id, 0, "w1") is not None
        assert repo.start_chunk(s, job_id, 1, "w2") is not None
        repo.upsert_observations(s, job_id, empty_frames(10, 14))  # chunk 1's first frames, while it runs
        repo.chunk_progress(s, job_id, 1, 4)
        repo.upsert_observations(s, job_id, empty_frames(0, 10))
        assert repo.finish_chunk(s, job_id, 0, 1.0) is False
        # the running chunk's frames are progress (frames_done), not yet detected frames
        assert s.get(Job, job_id).frames_detected == 10 and repo.frames_in_progress(s, job_id) == 4
        repo.upsert_observations(s, job_id, empty_frames(14, 20))
        assert repo.finish_chunk(s, job_id, 1, 1.0) is True
        assert s.get(Job, job_id).frames_detected == 20


def test_the_trajectory_stage_may_wait_for_running_chunks_only_when_nothing_else_waits(db_url):
    with transaction(db_url) as s:
        job_id = make_job(s).id
        repo.heartbeat(s, "a@host", "host", 11, "frames,trajectory")
        repo.mark_chunks_queued(s, job_id, [0, 1])
        assert repo.start_chunk(s, job_id, 0, "w1", "a@host", "d0") is not None
        # chunk 1 waits for a process: a stage waiting would keep one from it
        assert not repo.only_job_running_chunks(s, job_id) and not repo.last_work_held(s, job_id)
        assert repo.start_chunk(s, job_id, 1, "w2", "a@host", "d1") is not None
        assert repo.only_job_running_chunks(s, job_id)
        assert not repo.last_work_held(s, job_id)  # nobody holds the stage: the last chunk must send it
        assert repo.claim_trajectory(s, job_id, "a@host", "t0")
        assert repo.last_work_held(s, job_id)
        other = make_job(s).id  # another job waiting for the pool
        assert not repo.only_job_running_chunks(s, job_id) and not repo.last_work_held(s, job_id)
        repo.fail_job(s, other, "gone")
        assert repo.only_job_running_chunks(s, job_id) and repo.last_work_held(s, job_id)
        repo.upsert_observations(s, job_id, empty_frames(0, 20))
        assert repo.finish_chunk(s, job_id, 0, 1.0) is False
        assert repo.finish_chunk(s, job_id, 1, 1.0) is True
        # stage 1 is over: nothing to wait for, and what is left is the held stage's
        assert not repo.only_job_running_chunks(s, job_id) and repo.last_work_held(s, job_id)


def test_the_checkpoint_is_kept_beside_the_job_row_and_read_back_whole(db_url):
    """The checkpoint (megabytes for a long sequence) is written only when the stage checkpoints, in a row of
    its own: looks at the job and its progress updates never read or write it."""
    from sqlalchemy import inspect

    from services.pipeline.records import TrajectoryState

    with transaction(db_url) as s:
        job_id = make_job(s).id
        assert repo.trajectory_checkpoint(s, job_id) == (None, 0)
        assert "trajectory_blob" not in {c.key for c in inspect(Job).columns}
    state = TrajectoryState(next_id=3)
    with transaction(db_url) as s:
        repo.save_trajectory(s, job_id, state, 7)
    with transaction(db_url) as s:
        back, frames = repo.trajectory_checkpoint(s, job_id)
        assert isinstance(back, TrajectoryState)
        assert (back.next_id, frames, repo.get_job(s, job_id).frames_tracked) == (3, 7, 7)
        repo.save_trajectory(s, job_id, TrajectoryState(next_id=4, last_index=8), 9)  # replaced, not added
    with transaction(db_url) as s:
        back, frames = repo.trajectory_checkpoint(s, job_id)
        assert isinstance(back, TrajectoryState) and (back.next_id, back.last_index, frames) == (4, 8, 9)
        assert repo.job_stage(s, job_id) == "detect" and repo.job_stage(s, job_id + 1) is None
