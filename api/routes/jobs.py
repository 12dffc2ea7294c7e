"""``/v1/jobs``: create (202), list, status, result (JSON, TRC, BVH), per-frame answers and overlay images (the
dashboard's), cancel; each user sees only their own."""

from __future__ import annotations

import threading
from functools import cache
from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, status
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from api.deps import CensusDep, CurrentUser, QueueDep, SessionDep, SettingsDep, WorkerCensus, owned
from api.models import (
    MAX_ID,
    TRACK_ONLY,
    Error,
    JobCreate,
    JobFrames,
    JobOut,
    JobPage,
    JobStatus,
    PersonFrames,
    Progress,
    ResultDocument,
    StageProgress,
    Summary,
    Timings,
)
from api.paging import Cursor, Limit, PathId, next_cursor
from api.routes.sequences import owned_sequence
from services.jobs import registry, submit
from services.jobs.configure import resolve_config
from services.jobs.queue import FRAMES_QUEUE, TRAJECTORY_QUEUE
from services.jobs.status import JobNotDone, job_result
from services.persistence import repositories as repo
from services.persistence.models import Job, Library, SequenceRecord, User
from services.pipeline.config import PipelineConfig
from services.settings import Settings

if TYPE_CHECKING:
    from services.render.model import ModelRenderer

router = APIRouter(prefix="/jobs", tags=["jobs"])

STATUS: dict[str, JobStatus] = {
    "queued": "queued",
    "running": "running",
    "done": "succeeded",
    "failed": "failed",
    "cancelled": "cancelled",
}
"""The stored status (``done``) as the API names it (``succeeded``)."""


def _waiting(job: Job, census: WorkerCensus | None) -> str | None:
    if census is None or job.status not in ("queued", "running"):
        return None
    queue = FRAMES_QUEUE if job.stage == "detect" else TRAJECTORY_QUEUE
    counts = census.counts()
    if counts is None or counts.get(queue, 0) > 0:
        return None
    return f"no worker is consuming the queue {queue!r}; start one with 'posetrellis worker --queues {queue}'"


def _timings(doc: dict[str, Any] | None) -> Timings:
    doc = doc or {}
    return Timings(**{k: doc.get(k) for k in Timings.model_fields})


def job_out(job: Job, libraries: dict[str, str], census: WorkerCensus | None = None, running_frames: int = 0) -> JobOut:
    """The API's view of a job; ``libraries`` maps content hashes to registered names, ``running_frames``
    counts the frames done by its chunks still running (:func:`repositories.frames_in_progress`)."""
    total = int(job.frames_total)
    return JobOut(
        id=job.id,
        sequence_id=job.sequence_id,
        benchmark_id=job.submission_id,
        config=job.config_name,
        library=None if job.library_hash is None else libraries.get(job.library_hash),
        library_hash=job.library_hash,
        status=STATUS.get(job.status, "failed"),
        stage=job.stage,
        progress=Progress(
            detect=StageProgress(done=min(total, int(job.frames_detected) + running_frames), total=total),
            trajectory=StageProgress(done=int(job.frames_tracked), total=total),
        ),
        timings=_timings(job.timings),
        summary=None if job.summary is None else Summary.model_validate(job.summary),
        error=job.error,
        waiting=_waiting(job, census),
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
    )


def library_names(session: Session, jobs: list[Job]) -> dict[str, str]:
    hashes = {j.library_hash for j in jobs if j.library_hash}
    if not hashes:
        return {}
    rows = session.execute(
        select(Library.content_hash, Library.name).where(Library.content_hash.in_(hashes)).order_by(Library.id)
    )
    names: dict[str, str] = {}
    for digest, name in rows:
        names.setdefault(digest, name)
    return names


def owned_job(session: Session, job_id: int, user: User) -> Job:
    """The user's job, or a 404 (also for another user's)."""
    return owned(session, Job, job_id, user, f"no job {job_id}; list yours with GET /v1/jobs")


def job_config(
    session: Session,
    settings: Settings,
    name: str,
    overrides: dict[str, Any],
    library: str | None,
    chunk_size: int | None,
    seed: int,
) -> PipelineConfig:
    """The configuration of a job request: the named (or the server's default) library, except for
    ``track-only``, which runs without one because it was asked to."""
    try:
        if name == TRACK_ONLY:
            if library is not None:
                raise HTTPException(422, f"config {TRACK_ONLY!r} runs without a library; leave 'library' out")
            return resolve_config("single", overrides, seed=seed, chunk_size=chunk_size)
        try:
            lib = registry.resolve(session, library, settings.library)
        except registry.NoLibrary as exc:
            raise HTTPException(422, str(exc)) from None
        except (OSError, ValueError):
            raise HTTPException(
                503, "the server's default library (POSETRELLIS_LIBRARY) cannot be read; tell the operator"
            ) from None
        return resolve_config(name, overrides, seed=seed, chunk_size=chunk_size, library=registry.ref(lib))
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None


def create(
    session: Session,
    queue: Any,
    user: User,
    sequence_id: int,
    name: str,
    config: PipelineConfig,
    benchmark_id: int | None = None,
) -> Job:
    owned_sequence(session, sequence_id, user)
    job = submit.create_job(session, sequence_id, config, user_id=user.id, submission_id=benchmark_id)
    if name == TRACK_ONLY:
        job.config_name = TRACK_ONLY
    submit.enqueue(session, queue, job.id)
    return job


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobOut,
    responses={404: {"model": Error}, 422: {"model": Error}},
)
def create_job(
    req: JobCreate, session: SessionDep, user: CurrentUser, settings: SettingsDep, queue: QueueDep
) -> JobOut:
    """Queue a job on one of your sequences. Without ``library`` it uses the server's default library;
    ``config: track-only`` runs without one (people and roots only, ``joints`` null)."""
    config = job_config(session, settings, req.config, req.overrides, req.library, req.chunk_size, req.seed)
    job = create(session, queue, user, req.sequence_id, req.config, config)
    return job_out(job, library_names(session, [job]))


@router.get("", response_model=JobPage)
def list_jobs(
    session: SessionDep,
    user: CurrentUser,
    limit: Limit = 50,
    cursor: Cursor = None,
    benchmark_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
) -> JobPage:
    """Your jobs, newest first (of one benchmark with ``benchmark_id``)."""
    rows = repo.list_jobs(session, limit=limit + 1, submission_id=benchmark_id, user_id=user.id, before=cursor)
    names = library_names(session, rows)
    return JobPage(items=[job_out(j, names) for j in rows[:limit]], next_cursor=next_cursor(rows, limit))


@router.get("/{job_id}", response_model=JobOut, responses={404: {"model": Error}})
def get_job(job_id: PathId, session: SessionDep, user: CurrentUser, census: CensusDep) -> JobOut:
    """Status (queued, running, succeeded, failed, cancelled), progress per stage in frames, timings,
    the error if it failed, and why a queued job waits (no worker on its queue)."""
    job = owned_job(session, job_id, user)
    running = repo.frames_in_progress(session, job_id) if job.status == "running" and job.stage == "detect" else 0
    return job_out(job, library_names(session, [job]), census, running)


@router.get(
    "/{job_id}/result",
    responses={
        200: {
            "model": ResultDocument,
            "description": "the result document (format=json), or TRC / BVH text",
            "content": {"text/plain": {}},
        },
        404: {"model": Error},
        409: {"model": Error, "description": "the job has not succeeded"},
        422: {"model": Error, "description": "the result cannot be written in that format (for example no joints)"},
    },
    response_class=JSONResponse,
)
def get_result(
    job_id: PathId,
    session: SessionDep,
    user: CurrentUser,
    format: Annotated[Literal["json", "trc", "bvh"], Query(description="json (default), trc or bvh")] = "json",
) -> Response:
    """The result of a succeeded job: the versioned result document (docs/formats.md), or its TRC / BVH export."""
    owned_job(session, job_id, user)
    try:
        doc = job_result(session, job_id)
    except JobNotDone as exc:
        raise HTTPException(409, f"{exc}; poll GET /v1/jobs/{job_id} until its status is succeeded") from None
    except LookupError as exc:
        raise HTTPException(404, str(exc)) from None
    if format == "json":
        return JSONResponse(doc, headers={"Content-Disposition": f'attachment; filename="job-{job_id}.json"'})
    text = _export(format, doc)
    return PlainTextResponse(text, headers={"Content-Disposition": f'attachment; filename="job-{job_id}.{format}"'})


def _export(fmt: str, doc: dict[str, Any]) -> str:
    from services.io.bvh import write_result_bvh
    from services.io.trc import write_result_trc

    try:
        return write_result_trc(doc) if fmt == "trc" else write_result_bvh(doc)
    except ValueError as exc:
        raise HTTPException(422, f"this result cannot be written as {fmt}: {exc}") from None


def _rounded(values: Any, digits: int) -> list[float]:
    return [round(float(x), digits) for x in values]


def _cm(value: float | None) -> float | None:
    return None if value is None else round(value, 2)


@router.get("/{job_id}/frames", response_model=JobFrames, responses={404: {"model": Error}})
def get_frames(job_id: PathId, session: SessionDep, user: CurrentUser) -> JobFrames:
    """The job's answers per frame, compact (errors, roots and joints per person; misses per frame): those
    stored so far, for any status. What the dashboard plots; the result document has everything."""
    from services.body.model import JOINT_NAMES

    job = owned_job(session, job_id, user)
    rec = session.get(SequenceRecord, job.sequence_id)
    people: dict[int, PersonFrames] = {}
    for index, person, error, smoothed, root, joints in repo.answer_series(session, job_id):
        if person not in people:
            people[person] = PersonFrames(id=person, frames=[], error_cm=[], smoothed_error_cm=[], root=[], joints=[])
        p = people[person]
        p.frames.append(index)
        p.error_cm.append(_cm(error))
        p.smoothed_error_cm.append(_cm(smoothed))
        p.root.append(_rounded(root, 3))
        p.joints.append(None if joints is None else _rounded((x for joint in joints for x in joint), 3))
    evaluations = repo.evaluations(session, job_id) or []
    return JobFrames(
        job_id=job.id,
        status=STATUS.get(job.status, "failed"),
        fps=rec.fps if rec is not None else 0.0,
        frames=[] if rec is None else submit.sequence_indices(session, rec),
        joint_names=list(JOINT_NAMES),
        evaluated=[e.frame_index for e in evaluations],
        missed=[e.missed for e in evaluations],
        false_answers=[e.false_answers for e in evaluations],
        people=[people[k] for k in sorted(people)],
    )


@cache
def _renderer() -> ModelRenderer:
    from services.render.model import ModelRenderer

    return ModelRenderer()


_warming = threading.Lock()


def warm_overlays() -> None:
    """Build the overlay renderer and draw one small overlay in a background thread, once per process,
    so that a dashboard's first overlay does not wait for imports and compiled kernels (about 1 s here)."""
    if not _warming.acquire(blocking=False):
        return

    def warm() -> None:
        import numpy as np

        from services.geometry.camera import Camera, Rig
        from services.render.overlay import overlay_views

        cam = Camera.look_at("warm", (0.0, -4.0, 1.5), (0.0, 0.0, 1.0), 160, 120, 120.0)
        image = np.zeros((120, 160, 3), np.uint8)
        overlay_views({"warm": image}, Rig(cameras=(cam,)), [(0, np.zeros(13), (0.0, 0.0, 1.0))], _renderer())

    threading.Thread(target=warm, name="warm-overlays", daemon=True).start()


@router.get(
    "/{job_id}/overlay",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}, "description": "a PNG"},
        404: {"model": Error},
        422: {"model": Error, "description": "no such frame or camera in the job's sequence"},
        503: {"model": Error, "description": "the stored sequence cannot be read"},
    },
)
def get_overlay(
    job_id: PathId,
    session: SessionDep,
    user: CurrentUser,
    frame: Annotated[int, Query(ge=0, le=MAX_ID, description="the frame index")],
    camera: Annotated[str | None, Query(min_length=1, max_length=100, description="one camera; default all")] = None,
    scale: Annotated[float, Query(gt=0, le=1, description="the views' size relative to the images")] = 0.5,
) -> Response:
    """The job's on-line answers at one frame drawn on the camera images (each person in its track's colour),
    one camera or all of them side by side: a PNG. A frame without answers shows the images alone."""
    import cv2

    from services.io.files import FormatError
    from services.io.overlay import overlay_frame
    from services.io.sequence import open_sequence

    job = owned_job(session, job_id, user)
    rec = session.get(SequenceRecord, job.sequence_id)
    answers = [
        (a.person_id, a.online.angles, a.online.root)
        for a in repo.answers(session, job_id, frame_index=frame)
        if a.online.angles is not None
    ]
    try:
        with open_sequence(rec.storage_path if rec is not None else "") as seq:
            cameras = None if camera is None else [camera]
            image = overlay_frame(
                seq, frame, answers, _renderer(), cameras=cameras, scale=scale, label=f"frame {frame}"
            )
    except FormatError:
        raise HTTPException(
            503, f"frame {frame} of job {job_id}'s stored sequence cannot be read; tell the operator"
        ) from None
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    ok, png = cv2.imencode(".png", image, [int(cv2.IMWRITE_PNG_COMPRESSION), 1])
    if not ok:
        raise HTTPException(500, "the overlay image could not be encoded")
    cache_control = "private, max-age=3600" if job.status == "done" else "no-store"
    return Response(png.tobytes(), media_type="image/png", headers={"Cache-Control": cache_control})


@router.post("/{job_id}/cancel", response_model=JobOut, responses={404: {"model": Error}, 409: {"model": Error}})
def cancel_job(job_id: PathId, session: SessionDep, user: CurrentUser) -> JobOut:
    """Cancel a queued or running job: its tasks not yet done do nothing; its results so far are kept."""
    job = owned_job(session, job_id, user)
    if not repo.cancel_job(session, job_id):
        raise HTTPException(
            409,
            f"job {job_id} is {STATUS.get(job.status, job.status)}; only queued or running jobs can be cancelled",
        )
    session.refresh(job)
    return job_out(job, library_names(session, [job]))
