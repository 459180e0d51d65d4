"""The checks made before a request's body is read: API key, body size and upload deadline.

A wrong or missing key is refused (401) before any byte of the body is read, so it costs no
parsing and no inference. A declared Content-Length over the limit is refused at once (413); a
body without one is counted as it streams and refused when it passes the limit. An upload
that has not finished by the request's deadline is refused (408).
"""
from __future__ import annotations

import asyncio
import re
import secrets
import time
from urllib.parse import parse_qsl

from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import error_response
from .settings import ServeSettings

#: Paths anyone may read when an API key is set: the page, health probes and the API schema.
PUBLIC_PATHS = frozenset({"/", "/healthz", "/readyz", "/v1/openapi.json"})
PUBLIC_PREFIXES = ("/static/",)
DEADLINE_KEY = "litematch_deadline"
#: Query parameter names a client might put a key in; the server never reads a key from the URL.
_KEY_PARAM = re.compile(r"(api[_-]?)?key|token|access[_-]?token|auth(orization)?", re.IGNORECASE)
KEY_HEADERS = "'Authorization: Bearer KEY' or 'X-API-Key: KEY'"


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key.lower() == name:
            return value.decode("latin-1")
    return None


def presented_key(scope: Scope) -> str | None:
    """The key a request carries: ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``."""
    auth = _header(scope, b"authorization")
    if auth is not None and auth[:7].lower() == "bearer ":
        return auth[7:].strip()
    return _header(scope, b"x-api-key")


def key_in_query(scope: Scope) -> bool:
    """Whether the URL carries a parameter named like an API key (``?api_key=...``, ``?token=...``)."""
    query = scope.get("query_string", b"").decode("latin-1")
    return any(_KEY_PARAM.fullmatch(name) for name, _ in parse_qsl(query, keep_blank_values=True))


def needs_key(path: str) -> bool:
    return path not in PUBLIC_PATHS and not path.startswith(PUBLIC_PREFIXES)


class GuardMiddleware:
    """Refuse unauthorised, oversized and too-slow requests before the app reads them."""

    def __init__(self, app: ASGIApp, settings: ServeSettings):
        self.app, self.settings = app, settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        s = self.settings
        deadline = time.monotonic() + s.timeout_s
        scope.setdefault("state", {})[DEADLINE_KEY] = deadline
        refusal = self._refusal(scope)
        if refusal is not None:
            return await refusal(scope, receive, send)
        received, body_done = 0, False

        async def guarded_receive() -> Message:
            nonlocal received, body_done
            if body_done:
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), max(deadline - time.monotonic(), 0.0))
            except asyncio.TimeoutError:
                raise HTTPException(408, f"the upload did not finish within the {s.timeout_s:g} s request "
                                         "timeout; send smaller images or raise --timeout") from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                body_done = not message.get("more_body", False)
                if received > s.max_body_bytes:
                    raise HTTPException(413, _too_large(s.max_body_bytes))
            return message

        await self.app(scope, guarded_receive, send)

    def _refusal(self, scope: Scope) -> JSONResponse | None:
        """The 401 / 400 / 413 answer for a request that must not be read, or None."""
        s = self.settings
        if s.api_key is not None and needs_key(scope["path"]):
            key = presented_key(scope)
            if key is None and key_in_query(scope):
                return error_response(401, "unauthorized", "API key in the query string: this server reads "
                                      f"keys from a header only ({KEY_HEADERS}), since URLs end up in logs and "
                                      "browser history; send it that way", {"WWW-Authenticate": "Bearer"})
            if key is None or not secrets.compare_digest(key.encode(), s.api_key.encode()):
                what = "missing" if key is None else "wrong"
                return error_response(401, "unauthorized", f"API key {what}: send {KEY_HEADERS} "
                                      "with the key the server was started with", {"WWW-Authenticate": "Bearer"})
        length = _header(scope, b"content-length")
        if length is not None:
            if not length.isdigit():
                return error_response(400, "bad_request", f"Content-Length {length!r} is not a byte count")
            if int(length) > s.max_body_bytes:
                return error_response(413, "body_too_large", _too_large(s.max_body_bytes))
        return None


def _too_large(limit: int) -> str:
    return (f"the request body is over the server's limit of {limit} bytes ({limit / 2**20:.1f} MiB, "
            "--max-body-mb); send smaller or compressed (PNG/JPEG) images")
