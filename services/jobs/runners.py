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
from typing import Any

from services.hypotheses import load_library
from services.io.sequence import Sequence, load_sequence
from services.persistence import repositories as repo
from services.persistence.db import transaction
from services.persistence.models import Job, SequenceRecord, utcnow
from services.pipeline.config import PipelineConfig
from services.pipeline.result import build_result
from services.pipeline.run import sequence_backgrounds
from services.pipeline.stages import TrajectoryStage, detect_chunk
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


def run_detect(settings: Settings, job_id: int, chunk: int) -> bool:
    """Stage 1 for one chunk. Returns True when this call completed the job's last chunk
    (the caller then enqueues the trajectory task), False otherwise (also for duplicates)."""
    url = settings.database_url
    with transaction(url) as s:
        row = repo.start_chunk(s, job_id, chunk, worker_name())
        if row is None:
            return False
        job = s.get(Job, job_id)
        if job is None or job.status not in ("queued", "running"):
            return False
        seq_rec = s.get(SequenceRecord, job.sequence_id)
        if seq_rec is None:
            raise JobFailed(f"the job's sequence {job.sequence_id} is gone from the database")
        first, last = row.first_index, row.last_index
        config_doc = dict(job.config)
        path = seq_rec.storage_path
    config = PipelineConfig.from_dict(config_doc)
    seq = _open(path)
    indices = [i for i in seq.indices if first <= i <= last]
    start = time.perf_counter()
    try:
        library = None if config.library is None else load_library(config.library)
        rows = detect_chunk(seq.read_frame, seq.rig, indices, seq.indices, config, sequence_backgrounds(seq), library)
    except (ValueError, OSError) as exc:
        raise JobFailed(f"frames {first}-{last}: {exc}") from exc
    seconds = time.perf_counter() - start
    with transaction(url) as s:
        repo.upsert_observations(s, job_id, rows)
        return repo.finish_chunk(s, job_id, chunk, seconds)


def run_trajectory(settings: Settings, job_id: int) -> None:
    """Stage 2: in frame order, writing results every few frames; finishes the job."""
    url = settings.database_url
    with transaction(url) as s:
        job = s.get(Job, job_id)
        if job is None or job.status not in ("queued", "running") or job.stage != "trajectory":
            return
        seq_rec = s.get(SequenceRecord, job.sequence_id)
        if seq_rec is None:
            raise JobFailed(f"the job's sequence {job.sequence_id} is gone from the database")
        config = PipelineConfig.from_dict(dict(job.config))
        path = seq_rec.storage_path
        obs = [(o.frame_index, dict(o.payload), o.seconds) for o in repo.observations(s, job_id)]
        chunk_seconds = sum(c.seconds or 0.0 for c in repo.chunks_of(s, job_id))
        started = job.started_at
        repo.touch_trajectory(s, job_id, 0)
    seq = _open(path)
    missing = sorted(set(seq.indices) - {o[0] for o in obs})
    if missing:
        raise JobFailed(f"stage 1 left frames without observations: {missing[:10]}")
    gt = seq.groundtruth
    stage = TrajectoryStage(config, gt.people if gt is not None else None)
    batch: list[dict[str, Any]] = []
    all_rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    for k, (index, payload, _) in enumerate(obs):
        rows = stage.step(index, payload)
        batch.extend(rows)
        all_rows.extend(rows)
        if (k + 1) % RESULT_BATCH_FRAMES == 0 or k + 1 == len(obs):
            with transaction(url) as s:
                repo.upsert_results(s, job_id, batch)
                repo.touch_trajectory(s, job_id, k + 1)
            batch = []
    trajectory_seconds = time.perf_counter() - start
    compute = sum(o[2] for o in obs) + sum(r["seconds"] for r in all_rows)
    doc = build_result(all_rows, seq.indices, config.to_dict(), {}, compute)
    wall = None
    if started is not None:
        # SQLite returns naive datetimes (stored as UTC)
        st = started if started.tzinfo else started.replace(tzinfo=UTC)
        wall = (utcnow() - st).total_seconds()
    with transaction(url) as s:
        repo.finish_job(
            s,
            job_id,
            doc["summary"],
            {"detect_task_seconds": chunk_seconds, "trajectory_seconds": trajectory_seconds, "wall_seconds": wall},
        )


def fail(settings: Settings, job_id: int, reason: str) -> None:
    with transaction(settings.database_url) as s:
        repo.fail_job(s, job_id, reason)
