"""ORM models. Alembic migrations (``migrations/``) are the only source of the schema; these
classes must match them (a test compares the two)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class ApiToken(Base):
    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(12))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class Library(Base):
    """A registered exemplar library (``posetrellis library register``): jobs name it, workers load ``path``
    and refuse it when its content hash is no longer ``content_hash``."""

    __tablename__ = "libraries"
    __table_args__ = (UniqueConstraint("name", name="uq_libraries_name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    preset: Mapped[str | None] = mapped_column(String(40), nullable=True)
    content_hash: Mapped[str] = mapped_column(String(64))
    poses: Mapped[int] = mapped_column(Integer)
    exemplars: Mapped[int] = mapped_column(Integer)
    path: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class SequenceRecord(Base):
    """A user's sequence. The stored files are content-addressed and shared between users who upload the
    same content; the records are not (the content hash is unique per user)."""

    __tablename__ = "sequences"
    __table_args__ = (UniqueConstraint("user_id", "content_hash", name="uq_sequences_user_content"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    content_hash: Mapped[str] = mapped_column(String(64))
    storage_path: Mapped[str] = mapped_column(Text)
    cameras: Mapped[list[Any]] = mapped_column(JSON)
    frame_count: Mapped[int] = mapped_column(Integer)
    frame_indices: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    """The sequence's frame indices, increasing (null for sequences stored before migration 0003)."""
    fps: Mapped[float] = mapped_column(Float)
    has_groundtruth: Mapped[bool] = mapped_column(default=False)
    size_bytes: Mapped[int] = mapped_column(BigInteger, default=0)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True, index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Submission(Base):
    """A batch benchmark submission: one job per (sequence, configuration)."""

    __tablename__ = "submissions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    configs: Mapped[list[Any]] = mapped_column(JSON)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequences.id", ondelete="RESTRICT"), index=True)
    submission_id: Mapped[int | None] = mapped_column(
        ForeignKey("submissions.id", ondelete="SET NULL"), nullable=True, index=True
    )
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True, index=True)
    config_name: Mapped[str] = mapped_column(String(40))
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    library_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    status: Mapped[str] = mapped_column(String(20), default="queued", index=True)
    """queued, running, done, failed or cancelled (the API says ``succeeded`` for done)."""
    stage: Mapped[str] = mapped_column(String(20), default="detect")
    """detect (per-frame tasks), trajectory (the trajectory worker) or done."""
    frames_total: Mapped[int] = mapped_column(Integer)
    frames_detected: Mapped[int] = mapped_column(Integer, default=0)
    frames_tracked: Mapped[int] = mapped_column(Integer, default=0)
    timings: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    summary: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    trajectory_enqueued_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    trajectory_node: Mapped[str | None] = mapped_column(String(200), nullable=True)
    """The worker (its unique Celery node name, a ``workers`` row) running the trajectory stage now."""
    trajectory_task: Mapped[str | None] = mapped_column(String(64), nullable=True)
    """The Celery task id of that delivery: another delivery finds the stage held and does nothing."""
    table_input: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    """What a benchmark's table reads of the finished job's result (:func:`services.pipeline.result.table_input`),
    stored the first time it is asked for (null until then)."""


class JobCheckpoint(Base):
    """The trajectory stage's checkpoint of a job (migration ``0011``; it was part of the ``jobs`` row, where
    its megabytes were read and written again with every look at the job and every progress update in
    SQLite): a redelivered trajectory task resumes there. Written only when the stage checkpoints."""

    __tablename__ = "job_checkpoints"

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    frames: Mapped[int] = mapped_column(Integer)
    """Frames behind the checkpoint (``Job.frames_tracked`` is the progress: frames with committed answers)."""
    state: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    """The tracking-only stage's state (:func:`services.io.records.encode_state`)."""
    blob: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    """The temporal and PAPF configurations' state (:func:`services.io.temporal.encode_temporal_state`,
    :func:`services.io.papf.encode_papf_state`), instead of ``state``: 10.5 MB after 200 frames of
    ``s-det-pred``."""


class JobChunk(Base):
    """A contiguous run of frames processed by one per-frame task."""

    __tablename__ = "job_chunks"

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    chunk: Mapped[int] = mapped_column(Integer, primary_key=True)
    first_index: Mapped[int] = mapped_column(Integer)
    last_index: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(20), default="pending")
    """pending, queued, running (held by ``node``), done or failed."""
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    frames_done: Mapped[int] = mapped_column(Integer, default=0)
    """Frames of the chunk done so far by the task running it (the job's progress between chunks)."""
    enqueued_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    worker: Mapped[str | None] = mapped_column(String(200), nullable=True)
    """``host:pid`` of the process that ran (or runs) the chunk."""
    seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    node: Mapped[str | None] = mapped_column(String(200), nullable=True)
    """The worker holding the chunk while it runs (its unique Celery node name, a ``workers`` row)."""
    task_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    """The Celery task id of the delivery holding it: another delivery finds it held and does nothing."""


class TaskRun(Base):
    """One delivery that did work for a job: a chunk of stage 1 (``kind`` detect) or one stretch of the trajectory
    stage (``kind`` trajectory, ``chunk`` null: the stage runs in several deliveries while stage 1 goes on).
    The pool's timeline (:mod:`services.jobs.timeline`)."""

    __tablename__ = "task_runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(20))
    chunk: Mapped[int | None] = mapped_column(Integer, nullable=True)
    worker: Mapped[str] = mapped_column(String(200))
    """``host:pid`` of the process that ran it."""
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    cpu_seconds: Mapped[float] = mapped_column(Float)
    """CPU time (user and system) of the process over the run: below the wall time when the process waited
    (for the database, or for a core other work held)."""
    frames: Mapped[int] = mapped_column(Integer)
    """Frames the run processed (stage 1: its chunk's; trajectory: those it stepped through)."""


class Worker(Base):
    """A running worker's liveness: each ``posetrellis worker`` (Celery node) writes ``last_seen`` every
    ``POSETRELLIS_HEARTBEAT_SECONDS``; work held by a node silent for ``POSETRELLIS_WORKER_DEAD_SECONDS``
    is sent again (:mod:`services.jobs.recovery`)."""

    __tablename__ = "workers"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    host: Mapped[str] = mapped_column(String(200))
    pid: Mapped[int] = mapped_column(Integer)
    queues: Mapped[str] = mapped_column(String(200))
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    last_seen: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, index=True)


class FrameObservationRow(Base):
    """Stage-1 output of one frame (:func:`services.io.records.encode_observation`): people found,
    regions of interest, counts and timings in ``payload`` (JSON); candidates, verified hypotheses and
    image evidence in ``data`` (binary)."""

    __tablename__ = "frame_observations"

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    frame_index: Mapped[int] = mapped_column(Integer, primary_key=True)
    payload: Mapped[dict[str, Any]] = mapped_column(JSON)
    data: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    candidate_count: Mapped[int] = mapped_column(Integer, default=0)
    seconds: Mapped[float] = mapped_column(Float, default=0.0)


class FrameEvaluationRow(Base):
    """How one frame's answers compare with its ground truth (:class:`services.pipeline.records.FrameEvaluation`)."""

    __tablename__ = "frame_evaluations"

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    frame_index: Mapped[int] = mapped_column(Integer, primary_key=True)
    truth: Mapped[int] = mapped_column(Integer)
    answered: Mapped[int] = mapped_column(Integer)
    false_answers: Mapped[int] = mapped_column(Integer)


class FrameResult(Base):
    """The answer for one person in one frame, on-line and smoothed, with errors against ground truth."""

    __tablename__ = "frame_results"
    __table_args__ = (UniqueConstraint("job_id", "frame_index", "person_id", name="uq_frame_results_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    frame_index: Mapped[int] = mapped_column(Integer)
    person_id: Mapped[int] = mapped_column(Integer)
    root: Mapped[list[Any]] = mapped_column(JSON)
    angles: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    joints: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    error_cm: Mapped[float | None] = mapped_column(Float, nullable=True)
    root_error_cm: Mapped[float | None] = mapped_column(Float, nullable=True)
    smoothed_root: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    smoothed_angles: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    smoothed_joints: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    smoothed_error_cm: Mapped[float | None] = mapped_column(Float, nullable=True)
    log_likelihood: Mapped[float | None] = mapped_column(Float, nullable=True)
    """The answer's verification score, ``log p(O | pi)`` (natural log; null without one)."""
    candidate_count: Mapped[int] = mapped_column(Integer, default=0)
    seconds: Mapped[float] = mapped_column(Float, default=0.0)
