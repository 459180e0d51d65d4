"""Every error the service returns is JSON: ``{"error": {"code": ..., "message": ...}}``.

`ApiError` is what handlers raise; `install` maps it, Starlette's HTTP errors (404, 405),
FastAPI's validation errors (422) and anything unexpected (500, logged, never a traceback in
the response) onto that shape. Every body goes out through `error_response`, which `scrub`s its
message: an SDK error carrying a server file's path (a calibration, a checkpoint) says its base name.
"""
from __future__ import annotations

import functools
import logging
import os
import re
import tempfile
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

_LOG = logging.getLogger(__name__)
_CODES = {400: "bad_request", 401: "unauthorized", 404: "not_found", 405: "method_not_allowed",
          408: "request_timeout", 413: "body_too_large", 422: "invalid_request", 503: "unavailable",
          504: "timeout"}


#: A path component: anything but a separator, white space, quotes or the punctuation a message puts after it.
_PART = r"[^\s/\\'\"`<>|:;,()\[\]{}]+"
#: An absolute POSIX path of two or more components (``/srv/cal/stereo.yaml``), one under the home
#: (``~/cal/stereo.yaml``) or a Windows one (``C:\\cal\\stereo.yaml``); never one that follows a word
#: character (``PNG/JPEG``, ``max_side/scale``).
_ABSOLUTE = re.compile(rf"(?<![\w.:\\~-])(?:/(?:{_PART}/)+|~/(?:{_PART}/)*|[A-Za-z]:[\\/](?:{_PART}[\\/])*)"
                       rf"(?P<name>{_PART})")


@functools.lru_cache(maxsize=1)
def _roots() -> frozenset[str]:
    """The names at the top of this machine's file system (``tmp``, ``home``, ``work``, ...): ``/v1/models``
    in a message is a route, not a path, unless the server has a ``/v1``."""
    try:
        return frozenset(os.listdir("/"))
    except OSError:
        return frozenset()


def _cut(m: re.Match[str]) -> str:
    path = m.group(0)
    return m.group("name") if not path.startswith("/") or path.split("/")[1] in _roots() else path


def scrub(text: str) -> str:
    """`text` with every path on this server (absolute, under ``~`` or a Windows one) cut to its base name."""
    for root in {os.path.expanduser("~"), os.getcwd(), tempfile.gettempdir()}:
        if root.startswith("/") and re.search(r"\s", root):        # "/Users/Jane Doe/cal.yaml" as one path
            text = text.replace(root + "/", "/" + root.split("/")[1] + "/")
    return _ABSOLUTE.sub(_cut, text)


class ApiError(Exception):
    """An HTTP error with a machine-readable `code` and a `message` that says what to do."""

    def __init__(self, status: int, code: str, message: str, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.headers = status, code, message, headers


def error_response(status: int, code: str, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    """The JSON error body; the one place every error response is made, so the one that `scrub`s messages."""
    return JSONResponse({"error": {"code": code, "message": scrub(message)}}, status_code=status, headers=headers)


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err.get("loc", ()) if x != "body")
        parts.append(f"{where}: {err.get('msg', 'invalid')}" if where else str(err.get("msg", "invalid")))
    return "; ".join(parts) or "invalid request"


def install(app: FastAPI) -> None:
    """Register the JSON error handlers on `app`."""

    async def api_error(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ApiError)
        return error_response(exc.status, exc.code, exc.message, exc.headers)

    async def http_error(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        detail: Any = exc.detail
        return error_response(exc.status_code, _CODES.get(exc.status_code, "error"), str(detail),
                              getattr(exc, "headers", None))

    async def validation_error(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return error_response(422, "invalid_request", _validation_message(exc))

    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        _LOG.exception("internal error on %s %s", request.method, request.url.path, exc_info=exc)
        return error_response(500, "internal_error", "the server failed on this request; its log has the details")

    app.add_exception_handler(ApiError, api_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(Exception, unexpected)
