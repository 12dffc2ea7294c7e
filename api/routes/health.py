"""``GET /v1/health``: whether the API reaches its database and broker, and the workers on each queue."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from api.deps import CensusDep, QueueDep, SettingsDep
from api.models import Component, Health
from services.jobs.queue import QUEUES, broker_reachable
from services.persistence.db import database_problem

router = APIRouter(tags=["health"])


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
