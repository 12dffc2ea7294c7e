"""Stage runners: what a task does between receiving ids and returning ids (load, compute, store).

Both runners are idempotent: every write is an upsert keyed by job, frame (and person), and the
computation is deterministic, so a message delivered twice (a worker killed mid-task, a message
re-sent after a broker restart) changes nothing.
"""

from __future__ import annotations

import os
import socket
import time
from collections import OrderedDict
from datetime import UTC
from pathlib import Path

from sqlalchemy.orm import Session

from services.hypotheses import Library, load_library
from services.io.sequence import Sequence, load_sequence
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import Job, SequenceRecord, utcnow
from services.pipeline.config import PipelineConfig
from services.pipeline.frames import sequence_backgrounds
from services.pipeline.result import summary_of
from services.pipeline.stages import detect_chunk
from services.pipeline.temporal import TemporalStage, prediction_counts, stage_two
from services.settings import Settings

RESULT_BATCH_FRAMES = 5
"""The trajectory worker commits results (and progress) every this many frames."""


class JobFailed(Exception):
    """A permanent failure of a job (bad data, a bug): the job is marked failed with this reason."""


_SEQUENCES: OrderedDict[str, Sequence] = OrderedDict()


def _open(path: str) -> Sequence:
    """Sequences stay open per process (video captures, parsed calibration), a few at a time."""
    seq = _SEQUENCES.get(path)
    if seq is None:
        if not Path(path).is_dir():
            raise JobFailed(f"stored sequence {path} is missing")
        seq = load_sequence(path)
        _SEQUENCES[path] = seq
        while len(_SEQUENCES) > 4:
            _, old = _SEQUENCES.popitem(last=False)
            old.close()
    _SEQUENCES.move_to_end(path)
    return seq


def worker_name() -> str:
    """``host:pid`` of this process (stored with each chunk it runs)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _job_for_task(session: Session, job_id: int) -> tuple[Job, SequenceRecord] | None:
    job = session.get(Job, job_id)
    if job is None or job.status not in ("queued", "running"):
        return None
    seq_rec = session.get(SequenceRecord, job.sequence_id)
    if seq_rec is None:
        raise JobFailed(f"the job's sequence {job.sequence_id} is gone from the database")
    return job, seq_rec


def _config(job: Job) -> PipelineConfig:
    try:
        return PipelineConfig.from_dict(dict(job.config))
    except ValueError as exc:
        raise JobFailed(f"the job's stored configuration is not valid here: {exc}") from exc


def run_detect(settings: Settings, job_id: int, chunk: int) -> bool:
    """Stage 1 for one chunk. Returns True when this call completed the job's last chunk
    (the caller then enqueues the trajectory task), False otherwise (also for duplicates).

    Two short transactions (start, then store and finish) rather than one around the compute, which
    takes seconds and must not hold locks or a connection meanwhile."""
    url = settings.database_url
    with transaction(url) as s:
        row = repo.start_chunk(s, job_id, chunk, worker_name())
        if row is None:
            return False
        found = _job_for_task(s, job_id)
        if found is None:
            return False
        job, seq_rec = found
        first, last = row.first_index, row.last_index
        config = _config(job)
        path = seq_rec.storage_path
    seq = _open(path)
    indices = [i for i in seq.indices if first <= i <= last]
    start = time.perf_counter()
    try:
        library = None if config.library is None else _library(config)
        observations = detect_chunk(
            seq.read_frame, seq.rig, indices, seq.indices, config, sequence_backgrounds(seq), library
        )
    except (ValueError, OSError) as exc:
        raise JobFailed(f"frames {first}-{last}: {exc}") from exc
    seconds = time.perf_counter() - start
    with transaction(url) as s:
        repo.upsert_observations(s, job_id, observations)
        return repo.finish_chunk(s, job_id, chunk, seconds)


def _library(config: PipelineConfig) -> Library:
    """The job's library, refused when its content is not the one the job was configured with."""
    if config.library is None:
        raise JobFailed("the job names no library")
    try:
        library = load_library(config.library)
    except (OSError, ValueError) as exc:
        raise JobFailed(f"cannot load the job's library {config.library}: {exc}") from exc
    if library.content_hash != config.library_hash:
        raise JobFailed(
            f"the library at {config.library} has content hash {library.content_hash}, but the job was "
            f"configured with {config.library_hash}; it was rebuilt or replaced since"
        )
    return library


def run_trajectory(settings: Settings, job_id: int) -> None:
    """Stage 2: in frame order, committing answers with a checkpoint of the stage every few frames,
    so that a redelivered task resumes from the last checkpoint; finishes the job."""
    url = settings.database_url
    with transaction(url) as s:
        found = _job_for_task(s, job_id)
        if found is None or found[0].stage != "trajectory":
            return
        job, seq_rec = found
        config = _config(job)
        path = seq_rec.storage_path
        indices = repo.observation_indices(s, job_id)
        state, done = repo.trajectory_checkpoint(job)
        started = job.started_at
        repo.touch_trajectory(s, job_id)
    seq = _open(path)
    missing = sorted(set(seq.indices) - set(indices))
    if missing:
        raise JobFailed(f"stage 1 left frames without observations: {missing[:10]}")
    gt = seq.groundtruth
    try:
        stage = stage_two(config, seq.rig, gt.people if gt is not None else None, state, seq.read_frame)
    except ValueError as exc:
        raise JobFailed(str(exc)) from exc
    start = time.perf_counter()
    for k in range(done, len(indices), RESULT_BATCH_FRAMES):
        batch = indices[k : k + RESULT_BATCH_FRAMES]
        with transaction(url) as s:
            observations = repo.observations(s, job_id, batch[0], batch[-1])
        steps = [stage.step(obs) for obs in observations]
        last = k + len(batch) >= len(indices)
        # on-line answers first, then the earlier frames' smoothed ones (a later row replaces an earlier one)
        written = [a for st in steps for a in st.frame.answers] + [a for st in steps for a in st.smoothed]
        if last:
            written += list(stage.finish())
        written = list({(a.frame_index, a.person_id): a for a in written}.values())
        with transaction(url) as s:
            repo.upsert_answers(s, job_id, written)
            repo.upsert_evaluations(s, job_id, [st.frame.evaluation for st in steps if st.frame.evaluation is not None])
            tracked = k + len(batch)
            if (
                not isinstance(stage, TemporalStage)
                or last
                or (tracked - done) % settings.trajectory_checkpoint_frames == 0
            ):
                repo.save_trajectory(s, job_id, stage.state, tracked)
            else:
                repo.touch_trajectory(s, job_id, tracked)
    trajectory_seconds = time.perf_counter() - start
    with transaction(url) as s:
        answers = repo.answers(s, job_id)
        compute = repo.observation_seconds(s, job_id) + sum(a.seconds for a in answers)
        chunk_seconds = sum(c.seconds or 0.0 for c in repo.chunks_of(s, job_id))
        summary = summary_of(answers, repo.evaluations(s, job_id), len(indices), compute)
        wall = None
        if started is not None:
            # SQLite returns naive datetimes (stored as UTC)
            st = started if started.tzinfo else started.replace(tzinfo=UTC)
            wall = (utcnow() - st).total_seconds()
        repo.finish_job(
            s,
            job_id,
            summary,
            {
                "detect_task_seconds": chunk_seconds,
                "trajectory_seconds": trajectory_seconds,
                "wall_seconds": wall,
                "predictions": prediction_counts(stage),
            },
        )


def fail(settings: Settings, job_id: int, reason: str) -> None:
    with transaction(settings.database_url) as s:
        repo.fail_job(s, job_id, reason)
