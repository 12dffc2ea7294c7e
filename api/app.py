"""The HTTP API (FastAPI), versioned under ``/v1``: sequence uploads, libraries, jobs, benchmarks, health; and
the dashboard at ``/`` (:mod:`api.dashboard`), a static app that calls it.

Every route but ``/v1/health`` needs ``Authorization: Bearer <token>`` (``posetrellis users create``), and
each user sees only their own sequences, jobs, benchmarks and results (anyone else's id answers 404).
Routes live in :mod:`api.routes` by resource, their dependencies in :mod:`api.deps`, the request and
response models in :mod:`api.models`. Tasks are enqueued by name through :mod:`services.jobs.queue`;
the API never imports the workers. Every error is JSON with a ``detail``.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter, FastAPI, Request
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError, OperationalError

from api.dashboard import add_dashboard
from api.deps import WorkerCensus
from api.limits import BodyLimit, BodyTooLarge, too_large_detail
from api.routes import benchmarks, health, jobs, libraries, sequences
from services.io.files import FormatError
from services.jobs.queue import client
from services.settings import Settings, get_settings

log = logging.getLogger("posetrellis.api")
UPLOAD_PATH = "/v1/sequences"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API application for ``settings`` (default: from the environment)."""
    cfg = settings or get_settings()
    cfg.ensure_home()
    app = FastAPI(title="posetrellis", version="1.0.0", description=__doc__)
    app.state.settings = cfg
    app.state.queue = client(cfg)
    app.state.census = WorkerCensus(app.state.queue, broadcasts=not cfg.embedded_broker)

    v1 = APIRouter(prefix="/v1")
    for module in (health, sequences, libraries, jobs, benchmarks):
        v1.include_router(module.router)
    app.include_router(v1)
    add_dashboard(app)
    app.add_middleware(BodyLimit, upload_path=UPLOAD_PATH, upload_limit=cfg.max_upload_bytes)
    # result documents, per-frame series and exports are JSON or text that compress about tenfold; overlay
    # PNGs are compressed already
    app.add_middleware(
        GZipMiddleware, minimum_size=4096, compresslevel=6, exclude_content_types=("text/event-stream", "image/png")
    )

    @app.exception_handler(FormatError)
    async def _format_error(_: Request, exc: FormatError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @app.exception_handler(BodyTooLarge)
    async def _too_large(request: Request, exc: BodyTooLarge) -> JSONResponse:
        upload = request.url.path.rstrip("/") == UPLOAD_PATH
        return JSONResponse(
            status_code=413, content={"detail": too_large_detail(exc.limit, upload)}, headers={"Connection": "close"}
        )

    @app.exception_handler(OperationalError)
    async def _database_down(_: Request, exc: OperationalError) -> JSONResponse:
        log.warning("database unavailable: %s", str(exc.orig).splitlines()[0] if exc.orig else exc)
        return JSONResponse(
            status_code=503, content={"detail": "the database is unavailable; try again shortly (GET /v1/health)"}
        )

    @app.exception_handler(DBAPIError)
    async def _database_refused(_: Request, exc: DBAPIError) -> JSONResponse:
        log.error("database error: %s", exc)
        return JSONResponse(status_code=422, content={"detail": "the database refused this request's values"})

    @app.exception_handler(Exception)
    async def _internal(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error")
        return JSONResponse(
            status_code=500, content={"detail": "internal error; the server log has the details (nothing was stored)"}
        )

    return app
