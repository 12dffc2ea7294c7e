"""The dashboard: a small static app (HTML, CSS and plain JavaScript, no build step) at ``/`` that calls the
``/v1`` API with the user's token, kept in the browser tab's ``sessionStorage`` and sent only as the
``Authorization`` header (never in a URL). Its pages are described in docs/dashboard.md."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.responses import Response

STATIC = Path(__file__).resolve().parent / "static"
ASSETS = "/dashboard"

# the page runs only its own script and styles; overlays and downloads are blob: URLs made from fetched bytes
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    # revalidated on every load (an ETag answers 304), so an upgraded server never runs a stale script
    "Cache-Control": "no-cache",
}


class _Assets(StaticFiles):
    def file_response(self, *args: Any, **kwargs: Any) -> Response:
        response = super().file_response(*args, **kwargs)
        response.headers.update(HEADERS)
        return response


def add_dashboard(app: FastAPI) -> None:
    """Serve the dashboard at ``/`` and its assets under ``/dashboard/`` (neither is in the OpenAPI schema)."""

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        from api.routes.jobs import warm_overlays

        warm_overlays()  # a person opened the dashboard: overlays will follow
        return FileResponse(STATIC / "index.html", headers=HEADERS)

    app.mount(ASSETS, _Assets(directory=STATIC), name="dashboard")
