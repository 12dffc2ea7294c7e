"""Query and path parameters shared by the routes: paged lists (``?limit=`` 1 .. 500, ``?cursor=`` the
previous page's ``next_cursor``) and ids."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Path, Query

from api.models import MAX_ID

Limit = Annotated[int, Query(ge=1, le=500, description="items per page")]
Cursor = Annotated[
    int | None,
    Query(ge=1, le=MAX_ID, description="the previous page's next_cursor; omit for the first page"),
]


def next_cursor(rows: list[Any], limit: int) -> str | None:
    """The cursor after a page fetched with ``limit + 1`` rows (newest first), or None on the last page."""
    return str(rows[limit - 1].id) if len(rows) > limit else None


PathId = Annotated[int, Path(ge=1, le=MAX_ID, description="an id (1 .. 2^31 - 1)")]
"""An id in a path: out of range is a 422, not a database error."""
