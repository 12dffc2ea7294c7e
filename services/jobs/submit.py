"""Creating work: sequence records, jobs with their chunks, benchmark submissions, and enqueueing.

Every function takes a session and never commits: the caller owns the transaction (a FastAPI
request, a CLI command, a task). Task messages are sent only once that transaction commits
(:func:`services.persistence.db.after_commit`), so a worker never receives a job it cannot see.
"""

from __future__ import annotations

from celery import Celery, group
from sqlalchemy.orm import Session

from services.io.sequence import load_sequence
from services.jobs.queue import DETECT_TASK, TRAJECTORY_TASK
from services.persistence import repositories as repo
from services.persistence.db import after_commit
from services.persistence.models import Job, SequenceRecord, Submission
from services.persistence.storage import StoredSequence
from services.pipeline.config import PipelineConfig, job_chunks


def record_sequence(session: Session, stored: StoredSequence, user_id: int | None = None) -> SequenceRecord:
    """The database record of a stored sequence (storing the same content again reuses it)."""
    return repo.get_or_create_sequence(session, stored, user_id)


def sequence_indices(session: Session, sequence: SequenceRecord) -> list[int]:
    """A stored sequence's frame indices, from its record (read once from its files for records made
    before they were kept there, and kept from then on)."""
    if sequence.frame_indices is None:
        seq = load_sequence(sequence.storage_path)
        try:
            sequence.frame_indices = [int(i) for i in seq.indices]
        finally:
            seq.close()
        session.flush()
    return [int(i) for i in sequence.frame_indices]


def create_job(
    session: Session,
    sequence_id: int,
    config: PipelineConfig,
    user_id: int | None = None,
    submission_id: int | None = None,
) -> Job:
    """A queued job with its chunks for a stored sequence; the whole configuration is stored with it.

    Raises
    ------
    ValueError
        If the configuration needs stages that do not exist yet.
    LookupError
        If there is no such sequence.
    """
    config.check_available()
    rec = session.get(SequenceRecord, sequence_id)
    if rec is None:
        raise LookupError(f"no sequence {sequence_id}")
    indices = sequence_indices(session, rec)
    chunks = [(c[0], c[-1]) for c in job_chunks(indices, config)]
    return repo.create_job(
        session,
        rec,
        config.name,
        config.to_dict(),
        chunks,
        len(indices),
        user_id=user_id,
        submission_id=submission_id,
        library_hash=config.library_hash,
    )


def create_submission(session: Session, name: str, configs: list[str], user_id: int | None = None) -> Submission:
    """A batch benchmark submission (its jobs are created with ``submission_id``)."""
    return repo.create_submission(session, name, configs, user_id)


def submit_batch(
    session: Session,
    app: Celery,
    name: str,
    sequence_ids: list[int],
    configs: list[PipelineConfig],
    user_id: int | None = None,
) -> tuple[Submission, list[int]]:
    """A batch benchmark submission: one job per sequence and configuration (sequence-major), all
    enqueued, so their chunks run in parallel on whichever workers are free; returns the submission
    and its job ids. ``posetrellis bench table`` goes through here.

    Raises
    ------
    ValueError, LookupError
        As :func:`create_job`.
    """
    sub = create_submission(session, name, [c.name for c in configs], user_id)
    jobs = []
    for sequence_id in sequence_ids:
        for config in configs:
            job = create_job(session, sequence_id, config, user_id=user_id, submission_id=sub.id)
            enqueue(session, app, job.id)
            jobs.append(int(job.id))
    return sub, jobs


def enqueue(session: Session, app: Celery, job_id: int) -> int:
    """Mark the job's chunks that are not done as queued and send their per-frame tasks once the
    transaction commits; returns how many chunks that is."""
    todo = [c.chunk for c in repo.chunks_of(session, job_id) if c.status in ("pending", "queued")]
    repo.mark_chunks_queued(session, job_id, todo)
    if todo:
        # one group of by-name signatures; no chord: the database, not a result backend, joins the group
        signatures = group(app.signature(DETECT_TASK, args=[job_id, chunk]) for chunk in todo)
        after_commit(session, signatures.apply_async)
    return len(todo)


def enqueue_trajectory(app: Celery, job_id: int) -> None:
    """Send a job's trajectory task (after the transaction that moved the job to that stage committed)."""
    app.send_task(TRAJECTORY_TASK, args=[job_id])
