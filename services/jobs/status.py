"""Reading jobs: status and progress, the result document, and waiting for a job to finish."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from celery import Celery
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from services.jobs.recovery import reconcile
from services.persistence import repositories as repo
from services.persistence.db import dispose_engines, transaction
from services.persistence.models import Job, SequenceRecord
from services.pipeline.result import build_result, table_input
from services.settings import Settings


class JobNotDone(RuntimeError):
    """The job has no result yet (or failed); the message says which."""


def describe_job(job: Job) -> dict[str, Any]:
    """Status, stage, progress per stage, timings, summary and error of a job (JSON-ready)."""
    return {
        "id": job.id,
        "sequence_id": job.sequence_id,
        "submission_id": job.submission_id,
        "config": job.config_name,
        "status": job.status,
        "stage": job.stage,
        "frames_total": job.frames_total,
        "progress": {
            "detect": job.frames_detected / job.frames_total if job.frames_total else 1.0,
            "trajectory": job.frames_tracked / job.frames_total if job.frames_total else 1.0,
        },
        "frames_detected": job.frames_detected,
        "frames_tracked": job.frames_tracked,
        "summary": job.summary,
        "timings": job.timings,
        "error": job.error,
        "created_at": job.created_at.isoformat() if job.created_at else None,
        "finished_at": job.finished_at.isoformat() if job.finished_at else None,
    }


def job_status(session: Session, job_id: int) -> dict[str, Any]:
    """:func:`describe_job` of a job; ``LookupError`` if there is none."""
    job = repo.get_job(session, job_id)
    if job is None:
        raise LookupError(f"no job {job_id}")
    return describe_job(job)


def job_result(session: Session, job_id: int) -> dict[str, Any]:
    """The result document of a finished job, built from its stored answers.

    Raises
    ------
    LookupError
        If there is no such job (or its sequence is gone).
    JobNotDone
        If the job has not finished (or failed).
    """
    job = repo.get_job(session, job_id)
    if job is None:
        raise LookupError(f"no job {job_id}")
    if job.status != "done":
        raise JobNotDone(f"job {job_id} is {job.status}, not done" + (f": {job.error}" if job.error else ""))
    seq = session.get(SequenceRecord, job.sequence_id)
    if seq is None:
        raise LookupError(f"job {job_id}'s sequence {job.sequence_id} is gone")
    answers = repo.answers(session, job_id)
    compute = repo.observation_seconds(session, job_id) + sum(a.seconds for a in answers)
    sequence = {
        "id": seq.id,
        "name": seq.name,
        "content_hash": seq.content_hash,
        "cameras": seq.cameras,
        "frames": seq.frame_count,
        "fps": seq.fps,
    }
    indices = repo.observation_indices(session, job_id)
    evaluations = repo.evaluations(session, job_id)
    predictions = (job.timings or {}).get("predictions")
    return build_result(
        answers,
        evaluations,
        indices,
        dict(job.config),
        sequence,
        compute,
        job=describe_job(job),
        predictions=predictions,
    )


def table_inputs(session: Session, jobs: Sequence[Job]) -> list[dict[str, Any]]:
    """The table inputs (:func:`~services.pipeline.result.table_input`) of the finished jobs among ``jobs``, in
    their order: each is built from the job's result document once and kept with the job (a finished job's
    result does not change), so that a benchmark's table does not rebuild every result on each request."""
    out = []
    for job in jobs:
        if job.status != "done":
            continue
        if job.table_input is None:
            doc = table_input(job_result(session, job.id))
            # the table's rows are the configurations the benchmark asked for: a track-only job runs the single
            # configuration without a library, and its result names that
            doc["config"]["name"] = job.config_name
            job.table_input = doc
            session.flush()
        out.append(dict(job.table_input))
    return out


def wait(
    settings: Settings,
    app: Celery,
    job_id: int,
    progress: Callable[[dict[str, Any]], None] | None = None,
    poll: float = 0.5,
    timeout: float | None = None,
) -> dict[str, Any]:
    """Poll a job until it is done or failed, re-sending lost work as :func:`reconcile` does; returns
    the final status. Each poll is its own short transaction; database restarts are waited out.

    Raises
    ------
    TimeoutError
        If ``timeout`` seconds pass first.
    """
    each = None if progress is None else (lambda statuses: progress(statuses[0]))
    return wait_all(settings, app, [job_id], each, poll, timeout)[0]


def wait_all(
    settings: Settings,
    app: Celery,
    job_ids: list[int],
    progress: Callable[[list[dict[str, Any]]], None] | None = None,
    poll: float = 0.5,
    timeout: float | None = None,
) -> list[dict[str, Any]]:
    """:func:`wait` for several jobs (a submission's): polls until every one is done or failed and
    returns their final statuses in the order of ``job_ids``; ``progress`` gets all statuses each poll.

    Raises
    ------
    TimeoutError
        If ``timeout`` seconds pass first.
    """
    start = time.monotonic()
    last_reconcile = start
    while True:
        try:
            with transaction(settings.database_url) as s:
                statuses = [job_status(s, j) for j in job_ids]
        except OperationalError:
            dispose_engines()
            time.sleep(poll)
            continue
        if progress is not None:
            progress(statuses)
        if all(st["status"] in ("done", "failed") for st in statuses):
            return statuses
        now = time.monotonic()
        if now - last_reconcile > settings.heartbeat_seconds:
            try:
                with transaction(settings.database_url) as s:
                    reconcile(s, app, settings.stall_seconds, settings.worker_dead_seconds)
            except OperationalError:
                dispose_engines()
            last_reconcile = now
        if timeout is not None and now - start > timeout:
            left = [st["id"] for st in statuses if st["status"] not in ("done", "failed")]
            if len(job_ids) == 1:
                raise TimeoutError(
                    f"job {job_ids[0]} not finished after {timeout:g} s (status {statuses[0]['status']})"
                )
            raise TimeoutError(f"jobs {left} not finished after {timeout:g} s")
        time.sleep(poll)
