"""``GET /v1/health``: whether the API reaches its database and broker, and the workers on each queue."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy import text

from api.deps import CensusDep, QueueDep, SettingsDep
from api.models import Component, Health
from services.jobs.queue import QUEUES, broker_reachable
from services.persistence.db import engine_for

router = APIRouter(tags=["health"])


def database_problem(url: str) -> str | None:
    """None when the database answers, otherwise why not (one line, without the password)."""
    try:
        with engine_for(url).connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        msg = str(getattr(exc, "orig", None) or exc).strip().splitlines()
        return f"{type(exc).__name__}: {msg[0] if msg else ''}"
    return None


@router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "the database or the broker is down (named)"}},
)
def health(settings: SettingsDep, queue: QueueDep, census: CensusDep) -> JSONResponse:
    """200 once the database and the broker answer, 503 naming what is down otherwise (no token needed)."""
    db = database_problem(settings.database_url)
    broker = broker_reachable(queue)
    workers = census.counts() if broker is None else None
    doc = Health(
        status="ok" if db is None and broker is None else "unavailable",
        database=Component(ok=db is None, detail=db),
        broker=Component(ok=broker is None, detail=broker),
        workers=workers if workers is not None else dict.fromkeys(QUEUES, 0),
    )
    return JSONResponse(doc.model_dump(mode="json"), status_code=200 if doc.status == "ok" else 503)
