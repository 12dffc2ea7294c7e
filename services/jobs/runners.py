"""Stage runners: what a task does between receiving ids and returning ids (load, compute, store).

Both runners are idempotent: every write is an upsert keyed by job, frame (and person), and the
computation is deterministic, so a message delivered twice (a worker killed mid-task, a message
re-sent after a broker restart) changes nothing.
"""

from __future__ import annotations

import json
import os
import re
import socket
import time
from collections import OrderedDict
from datetime import UTC, timedelta
from pathlib import Path

from sqlalchemy.orm import Session

from services.hypotheses import Library, load_library
from services.io.sequence import Sequence, load_sequence, read_true_poses
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import Job, SequenceRecord, utcnow
from services.pipeline.config import PipelineConfig
from services.pipeline.frames import sequence_backgrounds
from services.pipeline.papf import papf_counts
from services.pipeline.records import FrameObservation
from services.pipeline.result import summary_of
from services.pipeline.stages import detect_frames
from services.pipeline.temporal import TemporalStage, prediction_counts, stage_two
from services.settings import Settings

RESULT_BATCH_FRAMES = 5
"""The trajectory worker commits results (and progress) every this many frames."""


PROGRESS_SECONDS = 1.0
"""A per-frame task stores the frames of its chunk done so far (and its progress) at most this often."""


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


class _Run:
    """A delivery's span for the pool's timeline: started now, recorded with its last transaction."""

    def __init__(self) -> None:
        self.started = utcnow()
        self.cpu = time.process_time()

    def record(self, session: Session, job_id: int, kind: str, chunk: int | None, frames: int) -> None:
        repo.record_task_run(
            session, job_id, kind, chunk, worker_name(), self.started, utcnow(), time.process_time() - self.cpu, frames
        )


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


def run_detect(
    settings: Settings, job_id: int, chunk: int, node: str | None = None, task_id: str | None = None
) -> bool:
    """Stage 1 for one chunk, held by the delivery ``task_id`` on the worker ``node`` while it runs.
    Returns True when the trajectory task should be sent (after this commits): this call completed the
    job's last chunk, or a chunk every earlier chunk of which is done (the trajectory stage, overlapping
    stage 1, can go on with its frames); False otherwise (also for duplicates: a chunk done, or held by
    another delivery on a live worker).

    Two short transactions (start, then store and finish) rather than one around the compute, which
    takes seconds and must not hold locks or a connection meanwhile."""
    url = settings.database_url
    run = _Run()
    with transaction(url) as s:
        row = repo.start_chunk(s, job_id, chunk, worker_name(), node, task_id, _dead_after(settings))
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
    reported = start
    observations: list[FrameObservation] = []
    stored = 0
    try:
        library = None if config.library is None else _library(config)
        for obs in detect_frames(
            seq.read_frame, seq.rig, indices, seq.indices, config, sequence_backgrounds(seq), library
        ):
            observations.append(obs)
            now = time.perf_counter()
            if len(observations) < len(indices) and now - reported >= PROGRESS_SECONDS:
                # the frames done so far, and the progress, in a short transaction of their own: the trajectory
                # stage can go on with them while this chunk runs (upserts: a redelivery stores the same rows)
                reported = now
                with transaction(url) as s:
                    repo.upsert_observations(s, job_id, observations[stored:])
                    repo.chunk_progress(s, job_id, chunk, len(observations))
                stored = len(observations)
    except (ValueError, OSError) as exc:
        raise JobFailed(f"frames {first}-{last}: {exc}") from exc
    seconds = time.perf_counter() - start
    with transaction(url) as s:
        repo.upsert_observations(s, job_id, observations[stored:])
        run.record(s, job_id, "detect", chunk, len(observations))
        if repo.finish_chunk(s, job_id, chunk, seconds):
            return True
        return repo.earlier_chunks_done(s, job_id, chunk)


def _dead_after(settings: Settings) -> timedelta:
    return timedelta(seconds=settings.worker_dead_seconds)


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


def _ready(session: Session, job_id: int, all_indices: list[int]) -> tuple[list[int], bool]:
    """The frames the trajectory stage can take now: the longest run from the first frame whose stage-1
    records are stored (in frame order), and whether stage 1 is over (every chunk done)."""
    stored = set(repo.observation_indices(session, job_id))
    complete = repo.job_stage(session, job_id) == "trajectory"
    if complete:
        missing = sorted(set(all_indices) - stored)
        if missing:
            raise JobFailed(f"stage 1 left frames without observations: {missing[:10]}")
    ready = []
    for i in all_indices:
        if i not in stored:
            break
        ready.append(i)
    return ready, complete


def run_trajectory(
    settings: Settings,
    job_id: int,
    node: str | None = None,
    task_id: str | None = None,
    dedicated: bool = False,
) -> None:
    """Stage 2, in frame order, on the frames stage 1 has finished so far: it starts with the first chunk
    and goes on as chunks finish (each chunk that extends the finished run from the first frame sends the
    task again), overlapping stage 1. Answers are committed with a checkpoint of the stage every few
    frames, and whenever the task runs out of frames, so that a redelivered task (or the next one)
    resumes from the last checkpoint; the task that reaches the last frame finishes the job. Held by
    the delivery ``task_id`` on the worker ``node`` while it runs (another delivery meanwhile does
    nothing; one that arrives as it stops is caught by the check under the job's lock below).

    ``dedicated``: this process takes no stage-1 work (its worker consumes only the trajectory queue), so
    waiting here for the running chunks' frames holds nothing stage 1 could use: the stage follows them while
    its job is the only unfinished one, even with chunks still waiting for a process."""
    url = settings.database_url
    run = _Run()
    with transaction(url) as s:
        found = _job_for_task(s, job_id)
        if found is None or found[0].stage not in ("detect", "trajectory"):
            return
        if not repo.claim_trajectory(s, job_id, node, task_id, _dead_after(settings)):
            return
        job, seq_rec = found
        config = _config(job)
        path = seq_rec.storage_path
        state, done = repo.trajectory_checkpoint(s, job_id)
        started = job.started_at
        spent = float((job.timings or {}).get("trajectory_seconds") or 0.0)
    seq = _open(path)
    all_indices = [int(i) for i in seq.indices]
    gt = seq.groundtruth
    try:
        true = read_true_poses(seq.root) if config.particle_filter else None
        stage = stage_two(
            config,
            seq.rig,
            gt.people if gt is not None else None,
            state,
            true.people if true is not None else None,
            seq.read_frame,
        )
    except ValueError as exc:
        raise JobFailed(str(exc)) from exc
    start = time.perf_counter()
    saved = done
    k = from_k = done
    with transaction(url) as s:
        ready, complete = _ready(s, job_id, all_indices)
    while True:
        while k < len(ready):
            batch = ready[k : k + RESULT_BATCH_FRAMES]
            with transaction(url) as s:
                if not repo.job_active(s, job_id):  # cancelled (or failed) meanwhile: stop here
                    return
                observations = repo.observations(s, job_id, batch[0], batch[-1])
            steps = [stage.step(obs) for obs in observations]
            last = complete and k + len(batch) >= len(all_indices)
            # on-line answers first, then the earlier frames' smoothed ones (a later row replaces an earlier one)
            written = [a for st in steps for a in st.frame.answers] + [a for st in steps for a in st.smoothed]
            if last:
                written += list(stage.finish())
            written = list({(a.frame_index, a.person_id): a for a in written}.values())
            k += len(batch)
            with transaction(url) as s:
                repo.upsert_answers(s, job_id, written)
                repo.upsert_evaluations(
                    s, job_id, [st.frame.evaluation for st in steps if st.frame.evaluation is not None]
                )
                if not isinstance(stage, TemporalStage) or last or (k - saved) >= settings.trajectory_checkpoint_frames:
                    repo.save_trajectory(s, job_id, stage.state, k)
                    saved = k
                else:
                    repo.touch_trajectory(s, job_id, k)
        if complete and k >= len(all_indices):
            break
        waited = _follow(settings, job_id, all_indices, k, run, from_k, dedicated)
        if waited is not None:
            ready, complete, idle = waited
            spent -= idle
            run, from_k = _Run(), k
            if len(ready) > k or complete:
                continue
        with transaction(url) as s:
            # let go first (the write takes the job's row lock, which a finishing chunk also takes), then
            # look again: a chunk that finished meanwhile either is seen here or sends the task afresh
            repo.release_trajectory(s, job_id, task_id)
            ready, complete = _ready(s, job_id, all_indices)
            if len(ready) > k or (complete and k >= len(all_indices)):
                repo.claim_trajectory(s, job_id, node, task_id, _dead_after(settings))
                continue
            if saved != k:
                repo.save_trajectory(s, job_id, stage.state, k)
            repo.record_timing(s, job_id, "trajectory_seconds", spent + time.perf_counter() - start)
            run.record(s, job_id, "trajectory", None, k - from_k)
            return
    trajectory_seconds = spent + time.perf_counter() - start
    with transaction(url) as s:
        answers = repo.answers(s, job_id)
        compute = repo.observation_seconds(s, job_id) + sum(a.seconds for a in answers)
        chunk_seconds = sum(c.seconds or 0.0 for c in repo.chunks_of(s, job_id))
        summary = summary_of(answers, repo.evaluations(s, job_id), len(all_indices), compute)
        wall = None
        if started is not None:
            # SQLite returns naive datetimes (stored as UTC)
            st = started if started.tzinfo else started.replace(tzinfo=UTC)
            wall = (utcnow() - st).total_seconds()
        run.record(s, job_id, "trajectory", None, k - from_k)
        repo.finish_job(
            s,
            job_id,
            summary,
            {
                "detect_task_seconds": chunk_seconds,
                "trajectory_seconds": trajectory_seconds,
                "wall_seconds": wall,
                "predictions": prediction_counts(stage),
                "papf": papf_counts(stage),
            },
        )


FOLLOW_POLL_SECONDS = 0.1
"""A trajectory stage following a running chunk looks for its next stored frames this often."""


def _follow(
    settings: Settings, job_id: int, all_indices: list[int], k: int, run: _Run, from_k: int, dedicated: bool = False
) -> tuple[list[int], bool, float] | None:
    """Wait in the task for the frames of the job's running chunks, while waiting costs nothing: the job is the
    only unfinished one and none of its chunks waits for a process, or (``dedicated``) this process takes no
    stage-1 work at all (the pool would otherwise be idle; a released stage would only be sent again when the
    chunk ends, and the frames it stores as it goes would wait for it). Returns the ready frames, whether
    stage 1 is over, and the seconds waited, once there are frames beyond ``k`` or stage 1 is over; None at
    once when waiting is not free, or after waiting ``stall_seconds`` for nothing (the caller then lets the
    stage go). The work done so far is recorded as its own task run first: the wait is idle time on the
    timeline."""
    url = settings.database_url

    def free(s: Session) -> bool:
        return repo.only_unfinished_job(s, job_id) if dedicated else repo.only_job_running_chunks(s, job_id)

    with transaction(url) as s:
        if not free(s):
            return None
        run.record(s, job_id, "trajectory", None, k - from_k)
    began = time.perf_counter()
    while time.perf_counter() - began < settings.stall_seconds:
        time.sleep(FOLLOW_POLL_SECONDS)
        with transaction(url) as s:
            ready, complete = _ready(s, job_id, all_indices)
            if len(ready) > k or complete:
                return ready, complete, time.perf_counter() - began
            if not free(s):
                break
    return [], False, time.perf_counter() - began


WARM_CACHE_PACKAGES = ("services.preprocess", "services.geometry")
"""The code the voxel lookups and empty-scene estimates come from: part of their cache entries' names."""


def use_warm_cache(settings: Settings) -> bool:
    """Keep this process's voxel lookups and empty-scene estimates in ``$POSETRELLIS_HOME/cache`` (unless
    ``POSETRELLIS_WARM_CACHE`` is 0): :func:`services.preprocess.pipeline.use_store`. Returns whether it does."""
    from services.io.warm_cache import ArrayCache, code_salt
    from services.preprocess.pipeline import use_store

    if not settings.warm_cache:
        use_store(None)
        return False
    use_store(ArrayCache(settings.cache_dir, code_salt(WARM_CACHE_PACKAGES)))
    return True


def prepare_sequence(path: str, config: PipelineConfig) -> None:
    """Make (or load, :func:`use_warm_cache`) what every chunk of the stored sequence at ``path`` needs first:
    :func:`services.preprocess.pipeline.prepare`. The sequence is opened and closed again here: open video
    files must not be shared by forked processes.

    Raises
    ------
    ValueError, OSError
        If the sequence cannot be read or does not fit the configuration.
    """
    from services.preprocess.pipeline import prepare

    seq = load_sequence(path)
    try:
        prepare(seq.read_frame, seq.rig, seq.indices, config.preprocess, sequence_backgrounds(seq))
    finally:
        seq.close()


def warm_up(settings: Settings, library: str | None = None, jobs: int = 8) -> list[int]:
    """Load what the pool processes of a worker would each load on their first task, once, before the pool
    forks (the processes then share it): the exemplar ``library`` and, for each unfinished job (up to
    ``jobs``, oldest first), its library and its sequence's voxel lookup and empty-scene seeds
    (:func:`prepare_sequence`). Returns the jobs warmed up for."""
    if library:
        load_library(library)
    with transaction(settings.database_url) as s:
        todo = []
        for job in repo.unfinished_jobs(s, jobs):
            seq_rec = s.get(SequenceRecord, job.sequence_id)
            if seq_rec is not None:
                todo.append((job.id, dict(job.config), seq_rec.storage_path))
    warmed = []
    seen: set[str] = set()
    for job_id, stored, path in todo:
        try:
            config = PipelineConfig.from_dict(stored)
            key = json.dumps([path, config.preprocess.to_dict()], sort_keys=True)
            if key in seen:
                warmed.append(job_id)  # a benchmark submission: many jobs on one sequence
                continue
            seen.add(key)
            if config.library is not None:
                _library(config)
            prepare_sequence(path, config)
        except (JobFailed, ValueError, OSError):
            continue  # the job's own task will fail it with the reason
        warmed.append(job_id)
    return warmed


def public_reason(reason: str, settings: Settings) -> str:
    """A failure's reason without the server's folders: a path inside a stored sequence is given relative
    to the sequence (``frames/cam0/000004.png``), any other under ``POSETRELLIS_HOME`` relative to it. The
    reason is shown over HTTP (job status, dashboard), which names no server path."""
    seqs = {str(settings.sequences_dir), str(settings.sequences_dir.resolve())}
    for folder in sorted(seqs, key=len, reverse=True):
        reason = re.sub(re.escape(folder + os.sep) + r"[^/\s]+" + re.escape(os.sep), "", reason)
    for folder in sorted({str(settings.home), str(settings.home.resolve())}, key=len, reverse=True):
        reason = reason.replace(folder + os.sep, "$POSETRELLIS_HOME/").replace(folder, "$POSETRELLIS_HOME")
    return reason


def fail(settings: Settings, job_id: int, reason: str) -> None:
    with transaction(settings.database_url) as s:
        repo.fail_job(s, job_id, public_reason(reason, settings))
