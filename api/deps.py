"""The API's dependencies in one place: settings, a session in one transaction, the current user, the
task client (which sends tasks by name; the API never imports the workers)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Annotated, TypeVar

from celery import Celery
from fastapi import Depends, Header, HTTPException, Request, status
from sqlalchemy.orm import Session

from services.jobs.queue import queue_consumers
from services.persistence import repositories as repo
from services.persistence.db import session_factory, transaction
from services.persistence.models import Job, SequenceRecord, Submission, User
from services.settings import Settings


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_session(settings: SettingsDep) -> Iterator[Session]:
    """A session inside one transaction for the request: committed when the route returns, rolled back
    when it raises (task messages go out only after the commit)."""
    session = session_factory(settings.database_url)()
    try:
        with session.begin():
            yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]


def get_queue(request: Request) -> Celery:
    queue: Celery = request.app.state.queue
    return queue


QueueDep = Annotated[Celery, Depends(get_queue)]


class WorkerCensus:
    """Workers per queue (:func:`services.jobs.queue.queue_consumers`), asked at most every ``ttl`` seconds:
    a broadcast waits for answers, which a job status poll must not do each time."""

    def __init__(self, app: Celery, ttl: float = 5.0, timeout: float = 1.0, broadcasts: bool = True) -> None:
        self.app, self.ttl, self.timeout, self.broadcasts = app, ttl, timeout, broadcasts
        self._at = -float("inf")
        self._counts: dict[str, int] | None = None
        self._lock = threading.Lock()

    def counts(self) -> dict[str, int] | None:
        """Workers per queue, or None where the broker cannot say (the embedded broker has no broadcast).

        The first call asks and waits; later ones answer from the last census and, when it is older than
        ``ttl``, start a new one in the background (a broadcast waits ``timeout`` for answers, which no
        request should)."""
        if not self.broadcasts:
            return None
        if self._at == -float("inf"):
            with self._lock:
                if self._at == -float("inf"):
                    self._refresh()
        elif time.monotonic() - self._at > self.ttl and self._lock.acquire(blocking=False):
            threading.Thread(target=self._refresh_and_release, daemon=True).start()
        return self._counts

    def _refresh(self) -> None:
        self._counts = queue_consumers(self.app, self.timeout)
        self._at = time.monotonic()

    def _refresh_and_release(self) -> None:
        try:
            self._refresh()
        finally:
            self._lock.release()


def get_census(request: Request) -> WorkerCensus:
    census: WorkerCensus = request.app.state.census
    return census


CensusDep = Annotated[WorkerCensus, Depends(get_census)]


Owned = TypeVar("Owned", SequenceRecord, Job, Submission)


def owned(session: Session, model: type[Owned], row_id: int, user: User, detail: str) -> Owned:
    """The user's row of ``model`` with this id, or a 404 with ``detail``: another user's id answers
    exactly as an id that does not exist."""
    row = session.get(model, row_id)
    if row is None or row.user_id != user.id:
        raise HTTPException(404, detail)
    return row


Authorization = Annotated[str | None, Header(description="Bearer <token> (posetrellis users create)")]


def _token(authorization: str | None) -> str:
    if not authorization or not authorization.lower().startswith("bearer ") or not authorization[7:].strip():
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing API token: send 'Authorization: Bearer <token>' (create one with 'posetrellis users create NAME')",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return authorization[7:].strip()


def _user(session: Session, token: str) -> User:
    user = repo.user_for_token(session, token)
    if user is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "unknown or revoked API token", headers={"WWW-Authenticate": "Bearer"}
        )
    return user


def get_current_user(session: SessionDep, authorization: Authorization = None) -> User:
    """The user of the request's bearer token, in the request's own transaction."""
    return _user(session, _token(authorization))


CurrentUser = Annotated[User, Depends(get_current_user)]


def get_uploading_user(settings: SettingsDep, authorization: Authorization = None) -> User:
    """The user of the request's bearer token, looked up in a short transaction of its own, so that an
    upload streams its body with no connection held (and is refused before a byte of it is read)."""
    token = _token(authorization)
    with transaction(settings.database_url) as s:
        return _user(s, token)


UploadingUser = Annotated[User, Depends(get_uploading_user)]
