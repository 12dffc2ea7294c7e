"""Repositories: queries and writes on a session. They never commit; the caller owns the transaction."""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Iterable, Mapping
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from services.persistence.models import (
    ApiToken,
    FrameObservation,
    FrameResult,
    Job,
    JobChunk,
    SequenceRecord,
    Submission,
    User,
    utcnow,
)
from services.persistence.storage import StoredSequence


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
    row = session.scalar(
        select(ApiToken).where(ApiToken.token_hash == hash_token(token), ApiToken.revoked_at.is_(None))
    )
    return None if row is None else session.get(User, row.user_id)


# -- sequences --------------------------------------------------------------------------------------
def get_or_create_sequence(session: Session, stored: StoredSequence, user_id: int | None = None) -> SequenceRecord:
    rec = session.scalar(select(SequenceRecord).where(SequenceRecord.content_hash == stored.content_hash))
    if rec is not None:
        return rec
    rec = SequenceRecord(
        name=stored.name,
        content_hash=stored.content_hash,
        storage_path=str(stored.path),
        cameras=list(stored.cameras),
        frame_count=stored.frame_count,
        fps=stored.fps,
        has_groundtruth=stored.has_groundtruth,
        size_bytes=stored.size_bytes,
        user_id=user_id,
    )
    session.add(rec)
    session.flush()
    return rec


def list_sequences(session: Session, limit: int = 100) -> list[SequenceRecord]:
    return list(session.scalars(select(SequenceRecord).order_by(SequenceRecord.id.desc()).limit(limit)))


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


def get_job(session: Session, job_id: int) -> Job | None:
    return session.get(Job, job_id)


def list_jobs(session: Session, limit: int = 100, submission_id: int | None = None) -> list[Job]:
    q = select(Job).order_by(Job.id.desc()).limit(limit)
    if submission_id is not None:
        q = q.where(Job.submission_id == submission_id)
    return list(session.scalars(q))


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


def start_chunk(session: Session, job_id: int, chunk: int, worker: str) -> JobChunk | None:
    """Record that a worker started a chunk; None if the chunk is already done (a duplicate delivery)."""
    row = session.get(JobChunk, (job_id, chunk))
    if row is None or row.status == "done":
        return None
    row.attempts += 1
    row.started_at = utcnow()
    row.worker = worker
    job = session.get(Job, job_id)
    if job is not None and job.status == "queued":
        job.status = "running"
        job.started_at = job.started_at or utcnow()
    return row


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
    done = session.scalar(select(func.count()).select_from(FrameObservation).where(FrameObservation.job_id == job_id))
    session.execute(update(Job).where(Job.id == job_id).values(frames_detected=int(done or 0)))
    remaining = session.scalar(
        select(func.count()).select_from(JobChunk).where(JobChunk.job_id == job_id, JobChunk.status != "done")
    )
    if remaining:
        return False
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.stage == "detect", Job.status.in_(("queued", "running")))
        .values(stage="trajectory", trajectory_enqueued_at=utcnow())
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


def stale_work(session: Session, stall: timedelta) -> tuple[list[tuple[int, int]], list[int]]:
    """Work whose messages may be lost: chunks queued or started longer than ``stall`` ago and not done, and
    jobs in the trajectory stage with no heartbeat for ``stall``."""
    cutoff = utcnow() - stall
    chunks = [
        (r.job_id, r.chunk)
        for r in session.scalars(
            select(JobChunk)
            .join(Job, Job.id == JobChunk.job_id)
            .where(
                Job.status.in_(("queued", "running")),
                JobChunk.status.in_(("pending", "queued")),
                func.coalesce(JobChunk.enqueued_at, Job.created_at) < cutoff,
            )
            .order_by(JobChunk.job_id, JobChunk.chunk)
        )
    ]
    jobs = list(
        session.scalars(
            select(Job.id).where(
                Job.status.in_(("queued", "running")),
                Job.stage == "trajectory",
                func.coalesce(Job.heartbeat_at, Job.trajectory_enqueued_at, Job.created_at) < cutoff,
            )
        )
    )
    return chunks, jobs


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
def upsert_observations(session: Session, job_id: int, rows: list[dict[str, Any]]) -> None:
    """Rows: ``frame_index``, ``payload`` (JSON), ``candidate_count``, ``seconds``."""
    upsert(session, FrameObservation, [dict(r, job_id=job_id) for r in rows], ["job_id", "frame_index"])


def observations(session: Session, job_id: int) -> list[FrameObservation]:
    return list(
        session.scalars(
            select(FrameObservation).where(FrameObservation.job_id == job_id).order_by(FrameObservation.frame_index)
        )
    )


def upsert_results(session: Session, job_id: int, rows: list[dict[str, Any]]) -> None:
    """Rows keyed by ``frame_index`` and ``person_id``; see :class:`FrameResult` for the columns."""
    upsert(session, FrameResult, [dict(r, job_id=job_id) for r in rows], ["job_id", "frame_index", "person_id"])


def results(session: Session, job_id: int) -> list[FrameResult]:
    return list(
        session.scalars(
            select(FrameResult)
            .where(FrameResult.job_id == job_id)
            .order_by(FrameResult.frame_index, FrameResult.person_id)
        )
    )
