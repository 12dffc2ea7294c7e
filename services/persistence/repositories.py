"""Repositories: queries and writes on a session. They never commit; the caller owns the transaction."""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Iterable, Mapping
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import ColumnElement, and_, delete, false, func, or_, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, aliased

from services.io.papf import decode_stage_blob, encode_papf_state
from services.io.records import decode_observation, decode_state, encode_observation, encode_state
from services.io.temporal import encode_temporal_state
from services.persistence.models import (
    ApiToken,
    FrameEvaluationRow,
    FrameObservationRow,
    FrameResult,
    Job,
    JobCheckpoint,
    JobChunk,
    Library,
    SequenceRecord,
    Submission,
    TaskRun,
    User,
    Worker,
    utcnow,
)
from services.persistence.storage import StoredSequence
from services.pipeline.papf import PapfState
from services.pipeline.records import (
    FrameEvaluation,
    FrameObservation,
    PersonAnswer,
    Pose3D,
    TemporalState,
    TrajectoryState,
)


# -- upserts ----------------------------------------------------------------------------------------
def upsert(session: Session, model: Any, rows: list[dict[str, Any]], keys: list[str]) -> None:
    """Insert rows, or update them where their ``keys`` exist (PostgreSQL and SQLite)."""
    if not rows:
        return
    table = model.__table__
    dialect = session.get_bind().dialect.name
    ins: Any
    if dialect == "postgresql":
        ins = postgresql.insert(table)
    elif dialect == "sqlite":
        ins = sqlite.insert(table)
    else:
        raise ValueError(f"upserts are implemented for PostgreSQL and SQLite, not {dialect}")
    columns = [c for c in rows[0] if c not in keys]
    stmt = ins.values(rows)
    stmt = stmt.on_conflict_do_update(index_elements=keys, set_={c: stmt.excluded[c] for c in columns})
    session.execute(stmt)


# -- users and tokens -------------------------------------------------------------------------------
def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def create_user(session: Session, name: str) -> tuple[User, str]:
    """Create a user with a fresh API token; returns the user and the token (shown once, stored hashed)."""
    name = name.strip()
    if not name or len(name) > 100:
        raise ValueError("a user name must have 1 to 100 characters")
    if session.scalar(select(User).where(User.name == name)) is not None:
        raise ValueError(f"user {name!r} exists already")
    user = User(name=name)
    session.add(user)
    session.flush()
    token = "pt_" + secrets.token_urlsafe(32)
    session.add(ApiToken(user_id=user.id, token_hash=hash_token(token), prefix=token[:10]))
    session.flush()
    return user, token


def user_for_token(session: Session, token: str) -> User | None:
    """The user owning an unrevoked token, or None."""
    # one query (each API request asks this first)
    return session.scalar(
        select(User)
        .join(ApiToken, ApiToken.user_id == User.id)
        .where(ApiToken.token_hash == hash_token(token), ApiToken.revoked_at.is_(None))
    )


def list_users(session: Session) -> list[tuple[User, int]]:
    """Every user with their number of unrevoked tokens, by id."""
    live = (
        select(ApiToken.user_id, func.count().label("n"))
        .where(ApiToken.revoked_at.is_(None))
        .group_by(ApiToken.user_id)
        .subquery()
    )
    rows = session.execute(
        select(User, func.coalesce(live.c.n, 0)).outerjoin(live, live.c.user_id == User.id).order_by(User.id)
    )
    return [(u, int(n)) for u, n in rows]


def revoke_user(session: Session, name: str) -> int:
    """Revoke every token of the user ``name``; returns how many were live.

    Raises
    ------
    LookupError
        If there is no such user.
    """
    user = session.scalar(select(User).where(User.name == name))
    if user is None:
        raise LookupError(f"no user {name!r}")
    res = session.execute(
        update(ApiToken).where(ApiToken.user_id == user.id, ApiToken.revoked_at.is_(None)).values(revoked_at=utcnow())
    )
    return int(getattr(res, "rowcount", 0) or 0)


# -- libraries --------------------------------------------------------------------------------------
def register_library(
    session: Session, name: str, path: str, content_hash: str, preset: str | None, poses: int, exemplars: int
) -> Library:
    """Register a library under ``name`` (again: the same name now points at this file and content).

    Raises
    ------
    ValueError
        If the name is empty or longer than 100 characters.
    """
    name = name.strip()
    if not name or len(name) > 100:
        raise ValueError("a library name must have 1 to 100 characters")
    lib = library_named(session, name)
    if lib is None:
        lib = Library(name=name)
        session.add(lib)
    lib.path, lib.content_hash, lib.preset, lib.poses, lib.exemplars = path, content_hash, preset, poses, exemplars
    session.flush()
    return lib


def library_named(session: Session, name: str) -> Library | None:
    return session.scalar(select(Library).where(Library.name == name))


def list_libraries(session: Session) -> list[Library]:
    return list(session.scalars(select(Library).order_by(Library.name)))


# -- sequences --------------------------------------------------------------------------------------
def get_or_create_sequence(session: Session, stored: StoredSequence, user_id: int | None = None) -> SequenceRecord:
    """The user's record of a stored sequence: each user has their own record of the same content."""
    owner = SequenceRecord.user_id.is_(None) if user_id is None else SequenceRecord.user_id == user_id
    rec = session.scalar(select(SequenceRecord).where(SequenceRecord.content_hash == stored.content_hash, owner))
    if rec is not None:
        return rec
    rec = SequenceRecord(
        name=stored.name,
        content_hash=stored.content_hash,
        storage_path=str(stored.path),
        cameras=list(stored.cameras),
        frame_count=stored.frame_count,
        frame_indices=list(stored.frame_indices),
        fps=stored.fps,
        has_groundtruth=stored.has_groundtruth,
        size_bytes=stored.size_bytes,
        user_id=user_id,
    )
    session.add(rec)
    session.flush()
    return rec


def list_sequences(
    session: Session, limit: int = 100, user_id: int | None = None, before: int | None = None
) -> list[SequenceRecord]:
    """Sequences newest first (of one user when ``user_id`` is given; ids below ``before`` when given)."""
    q = select(SequenceRecord).order_by(SequenceRecord.id.desc()).limit(limit)
    if user_id is not None:
        q = q.where(SequenceRecord.user_id == user_id)
    if before is not None:
        q = q.where(SequenceRecord.id < before)
    return list(session.scalars(q))


def sequence_in_use(session: Session, sequence_id: int) -> list[int]:
    """Ids of the unfinished jobs (queued or running) of a sequence."""
    return list(
        session.scalars(
            select(Job.id).where(Job.sequence_id == sequence_id, Job.status.in_(("queued", "running"))).order_by(Job.id)
        )
    )


def delete_sequence(session: Session, rec: SequenceRecord) -> bool:
    """Delete a sequence record with its finished jobs; True when no other record shares its stored files
    (the caller may then remove them, after the transaction commits)."""
    session.execute(delete(Job).where(Job.sequence_id == rec.id))
    session.delete(rec)
    session.flush()
    others = session.scalar(
        select(func.count()).select_from(SequenceRecord).where(SequenceRecord.storage_path == rec.storage_path)
    )
    return not others


# -- jobs -------------------------------------------------------------------------------------------
def create_job(
    session: Session,
    sequence: SequenceRecord,
    config_name: str,
    config: Mapping[str, Any],
    chunks: list[tuple[int, int]],
    frames_total: int,
    user_id: int | None = None,
    submission_id: int | None = None,
    library_hash: str | None = None,
) -> Job:
    """A queued job with its chunks (``(first_index, last_index)`` each, inclusive)."""
    job = Job(
        sequence_id=sequence.id,
        config_name=config_name,
        config=dict(config),
        frames_total=frames_total,
        user_id=user_id,
        submission_id=submission_id,
        library_hash=library_hash,
        status="queued",
        stage="detect",
        timings={},
    )
    session.add(job)
    session.flush()
    for k, (first, last) in enumerate(chunks):
        session.add(JobChunk(job_id=job.id, chunk=k, first_index=first, last_index=last, status="pending"))
    session.flush()
    return job


def create_submission(session: Session, name: str, configs: list[str], user_id: int | None = None) -> Submission:
    sub = Submission(name=name, configs=list(configs), user_id=user_id)
    session.add(sub)
    session.flush()
    return sub


def list_submissions(
    session: Session, limit: int = 100, user_id: int | None = None, before: int | None = None
) -> list[tuple[Submission, dict[str, int]]]:
    """Submissions newest first, each with its jobs counted by stored status (of one user when ``user_id``
    is given; ids below ``before`` when given)."""
    q = select(Submission).order_by(Submission.id.desc()).limit(limit)
    if user_id is not None:
        q = q.where(Submission.user_id == user_id)
    if before is not None:
        q = q.where(Submission.id < before)
    subs = list(session.scalars(q))
    counts: dict[int, dict[str, int]] = {s.id: {} for s in subs}
    if subs:
        rows = session.execute(
            select(Job.submission_id, Job.status, func.count())
            .where(Job.submission_id.in_(counts))
            .group_by(Job.submission_id, Job.status)
        )
        for sub_id, status, n in rows:
            if sub_id is not None:  # always, given the filter; the column is nullable
                counts[sub_id][status] = int(n)
    return [(s, counts[s.id]) for s in subs]


def get_job(session: Session, job_id: int) -> Job | None:
    return session.get(Job, job_id)


def job_stage(session: Session, job_id: int) -> str | None:
    """The job's stage (detect, trajectory or done), None when there is no such job."""
    return session.scalar(select(Job.stage).where(Job.id == job_id))


def list_jobs(
    session: Session,
    limit: int = 100,
    submission_id: int | None = None,
    user_id: int | None = None,
    before: int | None = None,
) -> list[Job]:
    """Jobs newest first (of one submission, of one user, with ids below ``before``, where given)."""
    q = select(Job).order_by(Job.id.desc()).limit(limit)
    if submission_id is not None:
        q = q.where(Job.submission_id == submission_id)
    if user_id is not None:
        q = q.where(Job.user_id == user_id)
    if before is not None:
        q = q.where(Job.id < before)
    return list(session.scalars(q))


def unfinished_jobs(session: Session, limit: int = 8) -> list[Job]:
    """Jobs queued or running, oldest first."""
    q = select(Job).where(Job.status.in_(("queued", "running"))).order_by(Job.id).limit(limit)
    return list(session.scalars(q))


def job_active(session: Session, job_id: int) -> bool:
    """Whether a job is still queued or running (a task of a cancelled job stops at its next step)."""
    return session.scalar(select(Job.status).where(Job.id == job_id)) in ("queued", "running")


def cancel_job(session: Session, job_id: int) -> bool:
    """Cancel a queued or running job: its tasks not yet done find it cancelled and do nothing (the
    runners skip jobs that are neither queued nor running). True if it was cancelled by this call."""
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_(("queued", "running")))
        .values(status="cancelled", finished_at=utcnow())
    )
    if getattr(res, "rowcount", 0) != 1:
        return False
    session.execute(
        update(JobChunk).where(JobChunk.job_id == job_id, JobChunk.status != "done").values(status="cancelled")
    )
    return True


def chunks_of(session: Session, job_id: int) -> list[JobChunk]:
    return list(session.scalars(select(JobChunk).where(JobChunk.job_id == job_id).order_by(JobChunk.chunk)))


def mark_chunks_queued(session: Session, job_id: int, chunk_ids: Iterable[int], now: datetime | None = None) -> None:
    ids = list(chunk_ids)
    if not ids:
        return
    session.execute(
        update(JobChunk)
        .where(JobChunk.job_id == job_id, JobChunk.chunk.in_(ids), JobChunk.status.in_(("pending", "queued")))
        .values(status="queued", enqueued_at=now or utcnow())
    )


def _alive(node: Any, cutoff: datetime) -> ColumnElement[bool]:
    """Whether the worker named by ``node`` (a column) has beaten since ``cutoff``."""
    return select(Worker.name).where(Worker.name == node, Worker.last_seen >= cutoff).exists()


def start_chunk(
    session: Session,
    job_id: int,
    chunk: int,
    worker: str,
    node: str | None = None,
    task_id: str | None = None,
    dead_after: timedelta = timedelta(seconds=15),
) -> JobChunk | None:
    """Claim a chunk for a delivery (``task_id``) on a worker (``node``); None if the chunk is done, failed,
    or held by another delivery on a worker that has beaten within ``dead_after`` (a duplicate message:
    the chunk is computed once at a time). The same delivery again (a pool process killed, the message
    requeued) takes it back. One conditional update, so two deliveries cannot both claim it."""
    now = utcnow()
    held = and_(JobChunk.status == "running", JobChunk.node.is_not(None), _alive(JobChunk.node, now - dead_after))
    same = JobChunk.task_id == task_id if task_id is not None else false()
    res = session.execute(
        update(JobChunk)
        .where(
            JobChunk.job_id == job_id,
            JobChunk.chunk == chunk,
            JobChunk.status.in_(("pending", "queued", "running")),
            or_(~held, same),
        )
        .values(
            status="running",
            attempts=JobChunk.attempts + 1,
            started_at=now,
            worker=worker,
            node=node,
            task_id=task_id,
        )
        .execution_options(synchronize_session=False)
    )
    if getattr(res, "rowcount", 0) != 1:
        return None
    row = session.get(JobChunk, (job_id, chunk), populate_existing=True)
    job = session.get(Job, job_id)
    if job is not None and job.status == "queued":
        job.status = "running"
        job.started_at = job.started_at or now
    return row


def chunk_progress(session: Session, job_id: int, chunk: int, frames_done: int) -> None:
    """Record how many frames of a running chunk are done (never for a chunk that is done already)."""
    session.execute(
        update(JobChunk)
        .where(JobChunk.job_id == job_id, JobChunk.chunk == chunk, JobChunk.status != "done")
        .values(frames_done=frames_done)
    )


def frames_in_progress(session: Session, job_id: int) -> int:
    """Frames done by a job's chunks that are still running (beyond ``Job.frames_detected``)."""
    n = session.scalar(
        select(func.sum(JobChunk.frames_done)).where(JobChunk.job_id == job_id, JobChunk.status != "done")
    )
    return int(n or 0)


def finish_chunk(session: Session, job_id: int, chunk: int, seconds: float) -> bool:
    """Mark a chunk done and count its frames; True exactly once: for the call that completed the last chunk."""
    res = session.execute(
        update(JobChunk)
        .where(JobChunk.job_id == job_id, JobChunk.chunk == chunk, JobChunk.status != "done")
        .values(status="done", finished_at=utcnow(), seconds=seconds)
    )
    if getattr(res, "rowcount", 0) != 1:
        return False
    # lock the job row before counting: two chunks finishing at once on PostgreSQL (read committed)
    # each counted before the other committed, and the later writer stored its stale count
    session.execute(select(Job.id).where(Job.id == job_id).with_for_update())
    # the frames of done chunks only: running chunks store theirs as they go, and count as in progress
    done = session.scalar(
        select(func.count())
        .select_from(FrameObservationRow)
        .join(
            JobChunk,
            and_(
                JobChunk.job_id == FrameObservationRow.job_id,
                FrameObservationRow.frame_index.between(JobChunk.first_index, JobChunk.last_index),
            ),
        )
        .where(FrameObservationRow.job_id == job_id, JobChunk.status == "done")
    )
    session.execute(update(Job).where(Job.id == job_id).values(frames_detected=int(done or 0)))
    remaining = session.scalar(
        select(func.count()).select_from(JobChunk).where(JobChunk.job_id == job_id, JobChunk.status != "done")
    )
    if remaining:
        return False
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.stage == "detect", Job.status.in_(("queued", "running")))
        .values(stage="trajectory", trajectory_enqueued_at=utcnow(), heartbeat_at=utcnow())
    )
    return getattr(res, "rowcount", 0) == 1


def fail_job(session: Session, job_id: int, reason: str) -> None:
    """Mark a job failed with a reason (once; a finished job stays as it is)."""
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_(("queued", "running")))
        .values(status="failed", error=reason[:4000], finished_at=utcnow())
    )
    session.execute(
        update(JobChunk).where(JobChunk.job_id == job_id, JobChunk.status != "done").values(status="failed")
    )


def take_lost_work(
    session: Session, stall: timedelta, dead_after: timedelta
) -> tuple[list[tuple[int, int]], list[int]]:
    """Work to send again, marked queued and held by nobody (one conditional update each, so that two
    reconcilers at once take it once): chunks held by a worker silent for ``dead_after`` (a worker killed
    whole); chunks queued for ``stall`` while no chunk at all was started (messages a broker restart lost); and the
    same two cases for jobs in the trajectory stage. Work held by a live worker is never taken, however
    long it runs. A running chunk or stage that names no worker (an older release) counts as lost after
    ``stall``. Returns ``(job, chunk)`` pairs and job ids, in order."""
    now = utcnow()
    stall_cut, dead_cut = now - stall, now - dead_after
    active = select(Job.id).where(Job.status.in_(("queued", "running")))
    created = select(Job.created_at).where(Job.id == JobChunk.job_id).scalar_subquery()
    # while workers keep starting chunks, the queue is being served: a chunk waiting its turn in a long
    # queue is not lost (re-sending it would only add a duplicate message per stall period)
    other = aliased(JobChunk)
    serving = select(other.job_id).where(other.started_at >= stall_cut).exists()
    chunk_lost = or_(
        and_(
            JobChunk.status.in_(("pending", "queued")),
            func.coalesce(JobChunk.enqueued_at, created) < stall_cut,
            ~serving,
        ),
        and_(
            JobChunk.status == "running",
            JobChunk.started_at < dead_cut,
            or_(
                and_(JobChunk.node.is_not(None), ~_alive(JobChunk.node, dead_cut)),
                and_(JobChunk.node.is_(None), JobChunk.started_at < stall_cut),
            ),
        ),
    )
    chunks = session.execute(
        update(JobChunk)
        .where(JobChunk.job_id.in_(active), chunk_lost)
        .values(status="queued", enqueued_at=now, node=None, task_id=None, frames_done=0)
        .returning(JobChunk.job_id, JobChunk.chunk)
        .execution_options(synchronize_session=False)
    ).all()
    last = func.coalesce(Job.heartbeat_at, Job.trajectory_enqueued_at, Job.created_at)
    jobs = session.scalars(
        update(Job)
        .where(
            Job.status.in_(("queued", "running")),
            or_(
                and_(
                    Job.stage.in_(("detect", "trajectory")),
                    Job.trajectory_node.is_not(None),
                    ~_alive(Job.trajectory_node, dead_cut),
                    last < dead_cut,
                ),
                # during stage 1 an idle trajectory stage is waiting for chunks, not lost
                and_(Job.stage == "trajectory", Job.trajectory_node.is_(None), last < stall_cut),
            ),
        )
        .values(trajectory_node=None, trajectory_task=None, heartbeat_at=now)
        .returning(Job.id)
        .execution_options(synchronize_session=False)
    ).all()
    return sorted((int(j), int(c)) for j, c in chunks), sorted(int(j) for j in jobs)


def claim_trajectory(
    session: Session, job_id: int, node: str | None, task_id: str | None, dead_after: timedelta = timedelta(seconds=15)
) -> bool:
    """Claim a job's trajectory stage for a delivery, as :func:`start_chunk` claims a chunk: False when the job
    is finished or another delivery on a live worker holds it. The stage may run while stage 1 still
    does (on the frames whose chunks are done, in order)."""
    now = utcnow()
    held = and_(Job.trajectory_node.is_not(None), _alive(Job.trajectory_node, now - dead_after))
    same = Job.trajectory_task == task_id if task_id is not None else false()
    res = session.execute(
        update(Job)
        .where(
            Job.id == job_id,
            Job.stage.in_(("detect", "trajectory")),
            Job.status.in_(("queued", "running")),
            or_(~held, same),
        )
        .values(trajectory_node=node, trajectory_task=task_id, heartbeat_at=now)
        .execution_options(synchronize_session=False)
    )
    return getattr(res, "rowcount", 0) == 1


def release_trajectory(session: Session, job_id: int, task_id: str | None) -> None:
    """The delivery ``task_id`` stops holding the job's trajectory stage (it has run out of frames for now)."""
    mine = Job.trajectory_task == task_id if task_id is not None else Job.trajectory_task.is_(None)
    session.execute(
        update(Job)
        .where(Job.id == job_id, mine)
        .values(trajectory_node=None, trajectory_task=None)
        .execution_options(synchronize_session=False)
    )


def only_unfinished_job(session: Session, job_id: int) -> bool:
    """Whether the job is unfinished (queued or running) and no other job is."""
    active = ("queued", "running")
    others = session.scalar(select(func.count()).select_from(Job).where(Job.status.in_(active), Job.id != job_id))
    return not others and job_active(session, job_id)


def only_job_running_chunks(session: Session, job_id: int) -> bool:
    """Whether the job is the only unfinished one and every chunk of it not done is running (none waits for a
    process, at least one runs): its trajectory stage then waits for their frames at no cost to other work."""
    if not only_unfinished_job(session, job_id):
        return False
    statuses = set(session.scalars(select(JobChunk.status).where(JobChunk.job_id == job_id, JobChunk.status != "done")))
    return statuses == {"running"}


def last_work_held(session: Session, job_id: int) -> bool:
    """Whether the job is the only unfinished one, none of its chunks waits for a process, and its trajectory
    stage is held: what is left of it is in the hands of running deliveries (the stage follows the running
    chunks' frames to the end, :func:`only_job_running_chunks`), so no message of it waits for a worker."""
    job = session.get(Job, job_id, populate_existing=True)
    if job is None or job.status not in ("queued", "running") or job.trajectory_node is None:
        return False
    others = session.scalar(
        select(func.count()).select_from(Job).where(Job.status.in_(("queued", "running")), Job.id != job_id)
    )
    waiting = session.scalar(
        select(func.count())
        .select_from(JobChunk)
        .where(JobChunk.job_id == job_id, JobChunk.status.in_(("pending", "queued")))
    )
    return not others and not waiting


def earlier_chunks_done(session: Session, job_id: int, chunk: int) -> bool:
    """Whether every chunk before ``chunk`` is done: then ``chunk`` finishing extends the frames the
    trajectory stage can go on with."""
    left = session.scalar(
        select(func.count())
        .select_from(JobChunk)
        .where(JobChunk.job_id == job_id, JobChunk.chunk < chunk, JobChunk.status != "done")
    )
    return not left


# -- worker liveness --------------------------------------------------------------------------------
def heartbeat(session: Session, name: str, host: str, pid: int, queues: str) -> None:
    """Record that a worker is alive now (its row is created on the first beat)."""
    now = utcnow()
    res = session.execute(update(Worker).where(Worker.name == name).values(last_seen=now))
    if getattr(res, "rowcount", 0) != 1:
        row = {"name": name, "host": host, "pid": pid, "queues": queues, "started_at": now, "last_seen": now}
        upsert(session, Worker, [row], ["name"])


def forget_worker(session: Session, name: str) -> None:
    """A worker that stops cleanly removes its row (what it held is then lost at once, not after a wait)."""
    session.execute(delete(Worker).where(Worker.name == name))


def forget_silent_workers(session: Session, older_than: timedelta) -> int:
    """Remove the rows of workers silent for ``older_than`` (killed, never stopped cleanly)."""
    res = session.execute(delete(Worker).where(Worker.last_seen < utcnow() - older_than))
    return int(getattr(res, "rowcount", 0) or 0)


def live_workers(session: Session, dead_after: timedelta) -> list[Worker]:
    """Workers that have beaten within ``dead_after``, by name."""
    cutoff = utcnow() - dead_after
    return list(session.scalars(select(Worker).where(Worker.last_seen >= cutoff).order_by(Worker.name)))


def record_timing(session: Session, job_id: int, name: str, seconds: float) -> None:
    """Set one entry of a job's ``timings`` (the trajectory stage's time so far, across its tasks)."""
    job = session.get(Job, job_id)
    if job is not None:
        job.timings = {**(job.timings or {}), name: float(seconds)}


def record_task_run(
    session: Session,
    job_id: int,
    kind: str,
    chunk: int | None,
    worker: str,
    started: datetime,
    finished: datetime,
    cpu_seconds: float,
    frames: int,
) -> None:
    """Record that a delivery did work for a job (a row of the pool's timeline, :class:`TaskRun`)."""
    session.add(
        TaskRun(
            job_id=job_id,
            kind=kind,
            chunk=chunk,
            worker=worker,
            started_at=started,
            finished_at=finished,
            cpu_seconds=float(cpu_seconds),
            frames=int(frames),
        )
    )


def task_runs(session: Session, job_ids: Iterable[int]) -> list[TaskRun]:
    """The task runs of the jobs, by start time."""
    ids = [int(j) for j in job_ids]
    if not ids:
        return []
    return list(
        session.scalars(select(TaskRun).where(TaskRun.job_id.in_(ids)).order_by(TaskRun.started_at, TaskRun.id))
    )


def touch_trajectory(session: Session, job_id: int, frames_tracked: int | None = None) -> None:
    values: dict[str, Any] = {"heartbeat_at": utcnow()}
    if frames_tracked is not None:
        values["frames_tracked"] = frames_tracked
    session.execute(update(Job).where(Job.id == job_id).values(**values))


def finish_job(session: Session, job_id: int, summary: Mapping[str, Any], timings: Mapping[str, Any]) -> None:
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_(("queued", "running")))
        .values(status="done", stage="done", summary=dict(summary), timings=dict(timings), finished_at=utcnow())
    )


# -- per-frame data ---------------------------------------------------------------------------------
def upsert_observations(session: Session, job_id: int, observations: list[FrameObservation]) -> None:
    """Store stage-1 records (upserts keyed by job and frame: a redelivered chunk overwrites its own rows)."""
    rows = []
    for obs in observations:
        payload, data = encode_observation(obs)
        rows.append(
            {
                "job_id": job_id,
                "frame_index": int(obs.index),
                "payload": payload,
                "data": data,
                "candidate_count": int(obs.candidate_count),
                "seconds": float(obs.seconds),
            }
        )
    upsert(session, FrameObservationRow, rows, ["job_id", "frame_index"])


def observation_indices(session: Session, job_id: int) -> list[int]:
    """The frames of a job that have stage-1 records, increasing."""
    return list(
        session.scalars(
            select(FrameObservationRow.frame_index)
            .where(FrameObservationRow.job_id == job_id)
            .order_by(FrameObservationRow.frame_index)
        )
    )


def observation_seconds(session: Session, job_id: int) -> float:
    """Stage 1's compute seconds over a job's frames."""
    total = session.scalar(select(func.sum(FrameObservationRow.seconds)).where(FrameObservationRow.job_id == job_id))
    return float(total or 0.0)


def observations(
    session: Session, job_id: int, first: int | None = None, last: int | None = None
) -> list[FrameObservation]:
    """A job's stage-1 records in frame order (those with ``first <= frame_index <= last`` when given).

    Raises
    ------
    ValueError
        If a record was stored in an older format.
    """
    q = select(FrameObservationRow).where(FrameObservationRow.job_id == job_id)
    if first is not None:
        q = q.where(FrameObservationRow.frame_index >= first)
    if last is not None:
        q = q.where(FrameObservationRow.frame_index <= last)
    rows = session.scalars(q.order_by(FrameObservationRow.frame_index))
    return [decode_observation(r.payload, r.data) for r in rows]


def _floats(a: Any) -> list[Any] | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def _array(v: Any) -> NDArray[np.float64] | None:
    return None if v is None else np.asarray(v, dtype=np.float64)


def answer_row(job_id: int, a: PersonAnswer) -> dict[str, Any]:
    """The ``frame_results`` row of an answer (:func:`answer_from_row` reads it back)."""
    sm = a.smoothed
    return {
        "job_id": job_id,
        "frame_index": int(a.frame_index),
        "person_id": int(a.person_id),
        "root": _floats(a.online.root),
        "angles": _floats(a.online.angles),
        "joints": _floats(a.online.joints),
        "error_cm": a.online.error_cm,
        "root_error_cm": a.root_error_cm,
        "smoothed_root": None if sm is None else _floats(sm.root),
        "smoothed_angles": None if sm is None else _floats(sm.angles),
        "smoothed_joints": None if sm is None else _floats(sm.joints),
        "smoothed_error_cm": None if sm is None else sm.error_cm,
        "log_likelihood": a.log_likelihood,
        "candidate_count": int(a.candidate_count),
        "seconds": float(a.seconds),
    }


def answer_from_row(r: FrameResult) -> PersonAnswer:
    """The answer a ``frame_results`` row holds."""
    smoothed = None
    if r.smoothed_root is not None:
        smoothed = Pose3D(
            root=np.asarray(r.smoothed_root, dtype=np.float64),
            angles=_array(r.smoothed_angles),
            joints=_array(r.smoothed_joints),
            error_cm=r.smoothed_error_cm,
        )
    return PersonAnswer(
        frame_index=int(r.frame_index),
        person_id=int(r.person_id),
        online=Pose3D(
            root=np.asarray(r.root, dtype=np.float64),
            angles=_array(r.angles),
            joints=_array(r.joints),
            error_cm=r.error_cm,
        ),
        smoothed=smoothed,
        root_error_cm=r.root_error_cm,
        log_likelihood=r.log_likelihood,
        candidate_count=int(r.candidate_count or 0),
        seconds=float(r.seconds or 0.0),
    )


def upsert_answers(session: Session, job_id: int, answers: list[PersonAnswer]) -> None:
    """Store answers, keyed by job, frame and person (a redone frame overwrites its own rows)."""
    upsert(session, FrameResult, [answer_row(job_id, a) for a in answers], ["job_id", "frame_index", "person_id"])


def answers(session: Session, job_id: int, frame_index: int | None = None) -> list[PersonAnswer]:
    """A job's answers by frame, then person (those of one frame with ``frame_index``)."""
    q = select(FrameResult).where(FrameResult.job_id == job_id)
    if frame_index is not None:
        q = q.where(FrameResult.frame_index == frame_index)
    rows = session.scalars(q.order_by(FrameResult.frame_index, FrameResult.person_id))
    return [answer_from_row(r) for r in rows]


def answer_series(
    session: Session, job_id: int
) -> list[tuple[int, int, float | None, float | None, list[float], list[list[float]] | None]]:
    """What a plot of a job's answers needs, by frame then person, without building the answers: frame
    index, person id, on-line and smoothed errors (cm), and the on-line root and joints as stored
    (``[x, y, z]`` and 8 of them, metres; joints None without a pose)."""
    rows = session.execute(
        select(
            FrameResult.frame_index,
            FrameResult.person_id,
            FrameResult.error_cm,
            FrameResult.smoothed_error_cm,
            FrameResult.root,
            FrameResult.joints,
        )
        .where(FrameResult.job_id == job_id)
        .order_by(FrameResult.frame_index, FrameResult.person_id)
    )
    return [(int(i), int(p), e, se, root, joints) for i, p, e, se, root, joints in rows]


def upsert_evaluations(session: Session, job_id: int, evaluations: list[FrameEvaluation]) -> None:
    """Store frames' evaluations against ground truth, keyed by job and frame."""
    rows = [
        {
            "job_id": job_id,
            "frame_index": int(e.frame_index),
            "truth": int(e.truth),
            "answered": int(e.answered),
            "false_answers": int(e.false_answers),
        }
        for e in evaluations
    ]
    upsert(session, FrameEvaluationRow, rows, ["job_id", "frame_index"])


def evaluations(session: Session, job_id: int) -> list[FrameEvaluation] | None:
    """A job's frame evaluations in frame order; None when it has none (a sequence without ground truth,
    or a job finished before they were kept)."""
    rows = list(
        session.scalars(
            select(FrameEvaluationRow)
            .where(FrameEvaluationRow.job_id == job_id)
            .order_by(FrameEvaluationRow.frame_index)
        )
    )
    if not rows:
        return None
    return [FrameEvaluation(r.frame_index, r.truth, r.answered, r.false_answers) for r in rows]


def save_trajectory(
    session: Session, job_id: int, state: TrajectoryState | TemporalState | PapfState, frames_tracked: int
) -> None:
    """Checkpoint the trajectory stage after ``frames_tracked`` frames (with the progress and the heartbeat)."""
    if isinstance(state, TemporalState):
        values: dict[str, Any] = {"state": None, "blob": encode_temporal_state(state)}
    elif isinstance(state, PapfState):
        values = {"state": None, "blob": encode_papf_state(state)}
    else:
        values = {"state": encode_state(state), "blob": None}
    # replaced without reading the previous checkpoint (megabytes) back first
    replaced = session.execute(
        update(JobCheckpoint)
        .where(JobCheckpoint.job_id == job_id)
        .values(frames=frames_tracked, **values)
        .execution_options(synchronize_session=False)
    )
    if not getattr(replaced, "rowcount", 0):
        session.add(JobCheckpoint(job_id=job_id, frames=frames_tracked, **values))
        session.flush()
    session.execute(update(Job).where(Job.id == job_id).values(frames_tracked=frames_tracked, heartbeat_at=utcnow()))


def trajectory_checkpoint(
    session: Session, job_id: int
) -> tuple[TrajectoryState | TemporalState | PapfState | None, int]:
    """Where a job's trajectory stage stands: its state (None before the first checkpoint) and the frames behind
    it."""
    row = session.get(JobCheckpoint, job_id)
    if row is None:
        return None, 0
    if row.blob is not None:
        return decode_stage_blob(row.blob), int(row.frames)
    if row.state is None:
        return None, 0
    return decode_state(row.state), int(row.frames)
