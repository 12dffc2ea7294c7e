"""Request body limits at the ASGI level, before any route reads a byte: a declared ``Content-Length``
over the limit is answered 413 at once, and a body that grows past it while streaming is cut off."""

from __future__ import annotations

import json
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

JSON_BODY_BYTES = 1024**2
"""Every request but a sequence upload carries a small JSON body (at most 1000 ids)."""


class BodyTooLarge(Exception):
    """The body went past its limit while streaming (answered 413 by the app's handler)."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"request body larger than the limit of {limit} bytes")
        self.limit = limit


def too_large_detail(limit: int, upload: bool) -> str:
    what = "upload" if upload else "request body"
    hint = " (POSETRELLIS_MAX_UPLOAD_BYTES)" if upload else "; upload sequences with POST /v1/sequences"
    return f"{what} larger than the limit of {limit} bytes{hint}"


class BodyLimit:
    """ASGI middleware: ``upload_limit`` bytes for ``POST <upload_path>``, :data:`JSON_BODY_BYTES` elsewhere."""

    def __init__(self, app: ASGIApp, upload_path: str, upload_limit: int) -> None:
        self.app, self.upload_path, self.upload_limit = app, upload_path, upload_limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        upload = scope["method"] == "POST" and scope["path"].rstrip("/") == self.upload_path
        limit = self.upload_limit if upload else JSON_BODY_BYTES
        declared = _content_length(scope)
        if declared is not None and declared > limit:
            await _send_413(send, too_large_detail(limit, upload))
            return
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        await self.app(scope, limited, send)


def _content_length(scope: Scope) -> int | None:
    for key, value in scope.get("headers", ()):
        if key == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


async def _send_413(send: Send, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers: list[Any] = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
    ]
    await send({"type": "http.response.start", "status": 413, "headers": headers})
    await send({"type": "http.response.body", "body": body})
