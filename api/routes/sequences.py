"""``/v1/sequences``: upload (streamed, validated before it is accepted), list, get, delete; each user sees
only their own."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from sqlalchemy.orm import Session

from api.deps import CurrentUser, SessionDep, SettingsDep, UploadingUser, owned
from api.models import Error, SequenceOut, SequencePage
from api.paging import Cursor, Limit, PathId, next_cursor
from api.upload import receive_archive
from services.io.files import FormatError
from services.jobs import submit
from services.persistence import repositories as repo
from services.persistence.db import after_commit, transaction
from services.persistence.models import SequenceRecord, User
from services.persistence.storage import store_sequence

router = APIRouter(prefix="/sequences", tags=["sequences"])

UPLOAD_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "properties": {"file": {"type": "string", "format": "binary", "description": ".zip or .tar.gz"}},
                "required": ["file"],
                "additionalProperties": False,
            }
        }
    },
}


def sequence_out(rec: SequenceRecord) -> SequenceOut:
    return SequenceOut(
        id=rec.id,
        name=rec.name,
        content_hash=rec.content_hash,
        cameras=list(rec.cameras),
        frames=rec.frame_count,
        fps=rec.fps,
        has_groundtruth=rec.has_groundtruth,
        size_bytes=rec.size_bytes,
        created_at=rec.created_at,
    )


def owned_sequence(session: Session, sequence_id: int, user: User) -> SequenceRecord:
    """The user's sequence, or a 404 (also for another user's)."""
    return owned(
        session, SequenceRecord, sequence_id, user, f"no sequence {sequence_id}; list yours with GET /v1/sequences"
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=SequenceOut,
    openapi_extra={"requestBody": UPLOAD_BODY},
    responses={413: {"model": Error}, 422: {"model": Error}, 401: {"model": Error}},
)
async def upload_sequence(request: Request, user: UploadingUser, settings: SettingsDep) -> SequenceOut:
    """Upload a sequence (``.zip`` or ``.tar.gz``, multipart field ``file``). The body is streamed to storage
    after the token is checked, and the sequence is validated (every frame decoded) before it is accepted;
    a refused upload leaves nothing behind. Uploading content you uploaded before returns that sequence."""
    settings.sequences_dir.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=".upload-", dir=settings.sequences_dir))
    try:
        archive = await receive_archive(
            request.headers.get("content-type", ""), request.stream(), folder, settings.max_upload_bytes
        )
        try:
            stored = await run_in_threadpool(store_sequence, archive, settings.sequences_dir, settings.archive_limits)
        except FormatError as exc:
            raise HTTPException(422, str(exc)) from None
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    with transaction(settings.database_url) as session:
        return sequence_out(submit.record_sequence(session, stored, user.id))


@router.get("", response_model=SequencePage, responses={401: {"model": Error}})
def list_sequences(session: SessionDep, user: CurrentUser, limit: Limit = 50, cursor: Cursor = None) -> SequencePage:
    """Your sequences, newest first, ``limit`` at a time (follow ``next_cursor``)."""
    rows = repo.list_sequences(session, limit=limit + 1, user_id=user.id, before=cursor)
    return SequencePage(items=[sequence_out(r) for r in rows[:limit]], next_cursor=next_cursor(rows, limit))


@router.get("/{sequence_id}", response_model=SequenceOut, responses={404: {"model": Error}})
def get_sequence(sequence_id: PathId, session: SessionDep, user: CurrentUser) -> SequenceOut:
    return sequence_out(owned_sequence(session, sequence_id, user))


@router.delete(
    "/{sequence_id}", status_code=204, responses={404: {"model": Error}, 409: {"model": Error}}, response_class=Response
)
def delete_sequence(sequence_id: PathId, session: SessionDep, user: CurrentUser, settings: SettingsDep) -> Response:
    """Delete a sequence with its finished jobs; refused (409) while a job of it is queued or running."""
    rec = owned_sequence(session, sequence_id, user)
    busy = repo.sequence_in_use(session, rec.id)
    if busy:
        raise HTTPException(
            409, f"sequence {sequence_id} is in use by job(s) {busy[:10]}; cancel them (POST /v1/jobs/ID/cancel) first"
        )
    path = Path(rec.storage_path)
    if repo.delete_sequence(session, rec) and path.parent == settings.sequences_dir:
        after_commit(session, lambda: shutil.rmtree(path, ignore_errors=True))
    return Response(status_code=204)
