"""The HTTP API (FastAPI): sequence uploads, jobs, batch benchmark submissions, results.

Every route but ``/health`` needs ``Authorization: Bearer <token>`` (``posetrellis users create``).
Tasks are enqueued by name through :mod:`services.jobs.queue`; the API never imports the workers.
"""

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, File, Header, HTTPException, Request, UploadFile, status
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy.orm import Session

from services.io.files import FormatError
from services.jobs import submit
from services.jobs.configure import resolve_config
from services.jobs.queue import client
from services.jobs.status import JobNotDone, describe_job, job_result, job_status
from services.persistence import repositories as repo
from services.persistence.db import session_factory
from services.persistence.models import SequenceRecord, User
from services.persistence.storage import store_sequence
from services.pipeline.config import CONFIG_NAMES, PipelineConfig
from services.settings import Settings, get_settings

MAX_UPLOAD_BYTES = 8 * 1024**3


class JobRequest(BaseModel):
    sequence_id: int
    config: str = Field(description=f"one of {', '.join(CONFIG_NAMES)}")
    chunk_size: int | None = Field(default=None, description="frames per per-frame task (default 25)")
    seed: int = 0


class SubmissionRequest(BaseModel):
    name: str = Field(min_length=1, max_length=200)
    sequence_ids: list[int] = Field(min_length=1)
    configs: list[str] = Field(min_length=1)
    chunk_size: int | None = Field(default=None, description="frames per per-frame task (default 25)")
    seed: int = 0


def _sequence_doc(rec: SequenceRecord) -> dict[str, Any]:
    return {
        "id": rec.id,
        "name": rec.name,
        "content_hash": rec.content_hash,
        "cameras": rec.cameras,
        "frames": rec.frame_count,
        "fps": rec.fps,
        "has_groundtruth": rec.has_groundtruth,
        "size_bytes": rec.size_bytes,
    }


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API application for ``settings`` (default: from the environment)."""
    cfg = settings or get_settings()
    cfg.ensure_home()
    app = FastAPI(title="posetrellis", version="0.1.0", description=__doc__)
    queue = client(cfg)

    def session_dep() -> Iterator[Session]:
        session = session_factory(cfg.database_url)()
        try:
            with session.begin():
                yield session
        finally:
            session.close()

    SessionDep = Annotated[Session, Depends(session_dep)]

    def current_user(session: SessionDep, authorization: Annotated[str | None, Header()] = None) -> User:
        if not authorization or not authorization.lower().startswith("bearer "):
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "missing API token: send 'Authorization: Bearer <token>' "
                "(create one with 'posetrellis users create NAME')",
            )
        user = repo.user_for_token(session, authorization.split(None, 1)[1].strip())
        if user is None:
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "unknown or revoked API token")
        return user

    UserDep = Annotated[User, Depends(current_user)]

    @app.exception_handler(FormatError)
    async def _format_error(_: Request, exc: FormatError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @app.get("/health")
    def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.post("/sequences", status_code=201)
    def upload_sequence(
        session: SessionDep,
        user: UserDep,
        file: Annotated[UploadFile, File(description=".zip or .tar.gz of a sequence")],
    ) -> dict[str, Any]:
        name = Path(file.filename or "upload").name
        if not name.lower().endswith((".zip", ".tar.gz", ".tgz")):
            raise HTTPException(422, f"upload a .zip or .tar.gz of a sequence folder, got {name!r}")
        tmpdir = Path(tempfile.mkdtemp(prefix=".upload-", dir=cfg.home))
        try:
            target = tmpdir / name
            with target.open("wb") as out:
                copied = 0
                while block := file.file.read(1 << 20):
                    copied += len(block)
                    if copied > MAX_UPLOAD_BYTES:
                        raise HTTPException(413, f"upload larger than {MAX_UPLOAD_BYTES} bytes")
                    out.write(block)
            stored = store_sequence(target, cfg.sequences_dir)
        finally:
            shutil.rmtree(tmpdir, ignore_errors=True)
        return _sequence_doc(submit.record_sequence(session, stored, user.id))

    @app.get("/sequences")
    def list_sequences(session: SessionDep, user: UserDep) -> list[dict[str, Any]]:
        return [_sequence_doc(r) for r in repo.list_sequences(session)]

    def _config(name: str, chunk_size: int | None, seed: int) -> PipelineConfig:
        try:
            return resolve_config(name, seed=seed, chunk_size=chunk_size)
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None

    def _create(
        session: Session, sequence_id: int, config: PipelineConfig, user: User, submission_id: int | None = None
    ) -> int:
        try:
            job = submit.create_job(session, sequence_id, config, user_id=user.id, submission_id=submission_id)
        except LookupError as exc:
            raise HTTPException(404, f"{exc}; upload it with POST /sequences") from None
        submit.enqueue(session, queue, job.id)
        return int(job.id)

    @app.post("/jobs", status_code=201)
    def create_job(req: JobRequest, session: SessionDep, user: UserDep) -> dict[str, Any]:
        job_id = _create(session, req.sequence_id, _config(req.config, req.chunk_size, req.seed), user)
        return job_status(session, job_id)

    @app.get("/jobs")
    def list_jobs(session: SessionDep, user: UserDep, submission_id: int | None = None) -> list[dict[str, Any]]:
        return [describe_job(j) for j in repo.list_jobs(session, submission_id=submission_id)]

    @app.get("/jobs/{job_id}")
    def get_job(job_id: int, session: SessionDep, user: UserDep) -> dict[str, Any]:
        try:
            return job_status(session, job_id)
        except LookupError as exc:
            raise HTTPException(404, str(exc)) from None

    @app.get("/jobs/{job_id}/result")
    def get_result(job_id: int, session: SessionDep, user: UserDep) -> JSONResponse:
        try:
            doc = job_result(session, job_id)
        except LookupError as exc:
            raise HTTPException(404, str(exc)) from None
        except JobNotDone as exc:
            raise HTTPException(409, f"{exc}; poll GET /jobs/{job_id} until its status is done") from None
        return JSONResponse(doc, headers={"Content-Disposition": f'attachment; filename="job-{job_id}.json"'})

    @app.post("/submissions", status_code=201)
    def create_submission(req: SubmissionRequest, session: SessionDep, user: UserDep) -> dict[str, Any]:
        configs = [_config(c, req.chunk_size, req.seed) for c in req.configs]
        missing = [i for i in req.sequence_ids if session.get(SequenceRecord, i) is None]
        if missing:
            raise HTTPException(404, f"no sequences {missing}; upload them with POST /sequences first")
        sub = submit.create_submission(session, req.name, [c.name for c in configs], user.id)
        jobs = [_create(session, seq_id, c, user, sub.id) for seq_id in req.sequence_ids for c in configs]
        return {"id": int(sub.id), "name": req.name, "jobs": jobs}

    @app.get("/submissions/{submission_id}")
    def get_submission(submission_id: int, session: SessionDep, user: UserDep) -> dict[str, Any]:
        jobs = [describe_job(j) for j in repo.list_jobs(session, limit=10000, submission_id=submission_id)]
        if not jobs:
            raise HTTPException(404, f"no submission {submission_id}")
        done = sum(j["status"] == "done" for j in jobs)
        return {"id": submission_id, "jobs": jobs, "done": done, "total": len(jobs)}

    return app
