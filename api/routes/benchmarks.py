"""``/v1/benchmarks``: many sequences times many configurations as one submission, its table, and the list."""

from __future__ import annotations

from fastapi import APIRouter, status
from sqlalchemy.orm import Session

from api.deps import CurrentUser, QueueDep, SessionDep, SettingsDep, owned
from api.models import BenchmarkBrief, BenchmarkCreate, BenchmarkOut, BenchmarkPage, BenchmarkRow, Error, TableRow
from api.paging import Cursor, Limit, PathId, next_cursor
from api.routes.jobs import create, job_config, job_out, library_names
from api.routes.sequences import owned_sequence
from services.bench.table import table_rows
from services.jobs import submit
from services.jobs.status import table_inputs
from services.persistence import repositories as repo
from services.persistence.models import SequenceRecord, Submission, User

router = APIRouter(prefix="/benchmarks", tags=["benchmarks"])


def benchmark_out(session: Session, sub: Submission) -> BenchmarkOut:
    jobs = sorted(repo.list_jobs(session, limit=100_000, submission_id=sub.id), key=lambda j: j.id)
    names = library_names(session, jobs)
    outs = [job_out(j, names) for j in jobs]
    rows = [
        BenchmarkRow(sequence_id=o.sequence_id, config=o.config, job_id=o.id, status=o.status, summary=o.summary)
        for o in sorted(outs, key=lambda o: (o.sequence_id, o.config))
    ]
    failed, seq_names = [], {}
    for j in jobs:
        seq = session.get(SequenceRecord, j.sequence_id)
        seq_names[j.sequence_id] = seq.name if seq is not None else str(j.sequence_id)
        if j.status == "failed":
            failed.append({"config": j.config_name, "sequence": seq_names[j.sequence_id], "error": j.error or "failed"})
    # each finished job's table input is built from its result once and kept with it (under the job's
    # configuration name: a track-only job's result says "single")
    results = table_inputs(session, jobs)
    order = list(dict.fromkeys(seq_names[k] for k in sorted(seq_names)))
    table = [TableRow(**r) for r in table_rows(results, list(sub.configs), failed=failed, sequences=order)]
    return BenchmarkOut(
        id=sub.id,
        table=table,
        name=sub.name,
        configs=list(sub.configs),
        done=sum(o.status == "succeeded" for o in outs),
        total=len(outs),
        rows=rows,
        jobs=outs,
        created_at=sub.created_at,
    )


def owned_benchmark(session: Session, benchmark_id: int, user: User) -> Submission:
    return owned(session, Submission, benchmark_id, user, f"no benchmark {benchmark_id}")


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=BenchmarkOut,
    responses={404: {"model": Error}, 422: {"model": Error}},
)
def create_benchmark(
    req: BenchmarkCreate, session: SessionDep, user: CurrentUser, settings: SettingsDep, queue: QueueDep
) -> BenchmarkOut:
    """Run every configuration on every one of your sequences as one submission (one job each)."""
    for seq_id in dict.fromkeys(req.sequence_ids):
        owned_sequence(session, seq_id, user)
    names = list(dict.fromkeys(req.configs))
    configs = [job_config(session, settings, c, {}, req.library, req.chunk_size, req.seed) for c in names]
    sub = submit.create_submission(session, req.name, names, user.id)
    for seq_id in dict.fromkeys(req.sequence_ids):
        for name, config in zip(names, configs, strict=True):
            create(session, queue, user, seq_id, name, config, benchmark_id=sub.id)
    return benchmark_out(session, sub)


@router.get("/{benchmark_id}", response_model=BenchmarkOut, responses={404: {"model": Error}})
def get_benchmark(benchmark_id: PathId, session: SessionDep, user: CurrentUser) -> BenchmarkOut:
    """The benchmark's rows (one per sequence and configuration, with each job's summary) and its jobs."""
    return benchmark_out(session, owned_benchmark(session, benchmark_id, user))


@router.get("", response_model=BenchmarkPage)
def list_benchmarks(session: SessionDep, user: CurrentUser, limit: Limit = 50, cursor: Cursor = None) -> BenchmarkPage:
    """Your benchmarks, newest first, with how many of their jobs succeeded and failed."""
    rows = repo.list_submissions(session, limit=limit + 1, user_id=user.id, before=cursor)
    items = [
        BenchmarkBrief(
            id=sub.id,
            name=sub.name,
            configs=list(sub.configs),
            done=counts.get("done", 0),
            failed=counts.get("failed", 0),
            total=sum(counts.values()),
            created_at=sub.created_at,
        )
        for sub, counts in rows[:limit]
    ]
    return BenchmarkPage(items=items, next_cursor=next_cursor([sub for sub, _ in rows], limit))
