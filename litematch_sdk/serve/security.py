"""What every response and log line carries or leaves out: the Host allow-list, the security
headers, and query strings redacted from the logs.

* **Host allow-list** (`HostCheckMiddleware`, Starlette's `TrustedHostMiddleware` with a JSON
  answer): a page on another site that rebinds its DNS name to 127.0.0.1 reaches a loopback
  server with its own name in ``Host``; a server bound to loopback answers only to the loopback
  names (`LOOPBACK_NAMES`), one bound elsewhere to ``--allowed-host`` (any host when none is given).
* **Security headers** (`SecurityHeadersMiddleware`): ``X-Content-Type-Options: nosniff``, the
  page's Content-Security-Policy and ``Referrer-Policy`` on every response, static files and
  errors included.
* **Redacted query strings** (`RedactQuery`): the API takes no query parameters, so a value in one
  (an API key pasted into a URL) is replaced by ``REDACTED`` in every uvicorn log line.
"""
from __future__ import annotations

import logging
import re
from collections.abc import Sequence

from starlette.datastructures import Headers, MutableHeaders
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import error_response

#: The names a client on this machine reaches a loopback server by.
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
#: Scripts and styles from this server only; no CDN, no inline code, no framing.
CSP = ("default-src 'self'; img-src 'self' data: blob:; object-src 'none'; frame-ancestors 'none'; "
       "base-uri 'none'")
SECURITY_HEADERS = {"Content-Security-Policy": CSP, "X-Content-Type-Options": "nosniff",
                    "Referrer-Policy": "no-referrer"}
#: The loggers whose lines may hold a request's URL.
URL_LOGGERS = ("uvicorn.access", "uvicorn.error")
_QUERY_VALUE = re.compile(r"([?&][^=&#\s\"]*=)[^&#\s\"]*")


def allowed_hosts(host: str, loopback: bool, given: Sequence[str]) -> tuple[str, ...]:
    """The Host names a server bound to `host` answers to: `given` when any, else the loopback
    names (and `host`) for a loopback bind, else any ("*")."""
    if given:
        return tuple(h.lower() for h in given)
    if loopback:
        return tuple(dict.fromkeys((*LOOPBACK_NAMES, host.lower())))
    return ("*",)


def _host_name(value: str | None) -> str | None:
    """The name in a Host header without its port (IPv6 without its brackets), lower-cased."""
    if not value:
        return None
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        return value[1:end] if end > 0 else None
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class HostCheckMiddleware(TrustedHostMiddleware):
    """Starlette's TrustedHostMiddleware (its pattern rules: exact names, ``*.example.com``, ``*``)
    answering a foreign Host with a JSON 400 that names the flag to change, never a redirect."""

    def __init__(self, app: ASGIApp, allowed_hosts: Sequence[str]):
        super().__init__(app, allowed_hosts=list(allowed_hosts), www_redirect=False)

    def _allows(self, name: str | None) -> bool:
        return name is not None and any(name == p or (p.startswith("*.") and name.endswith(p[1:]))
                                        for p in self.allowed_hosts)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.allow_any or scope["type"] != "http":
            return await self.app(scope, receive, send)
        name = _host_name(Headers(scope=scope).get("host"))
        if self._allows(name):
            return await self.app(scope, receive, send)
        shown = "no Host header" if name is None else f"Host {name[:64]!r}"
        await error_response(400, "untrusted_host", f"{shown} is not a name this server answers to "
                             f"({', '.join(self.allowed_hosts)}); reach it by one of those, or start it with "
                             "--allowed-host NAME (repeatable)")(scope, receive, send)


class SecurityHeadersMiddleware:
    """Add `SECURITY_HEADERS` to every HTTP response (headers a handler set itself are kept)."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS.items():
                    headers.setdefault(name, value)
            await send(message)

        await self.app(scope, receive, with_headers)


def redact(text: str) -> str:
    """`text` with the value of every query parameter replaced by REDACTED."""
    return _QUERY_VALUE.sub(r"\1REDACTED", text) if "?" in text else text


class RedactQuery(logging.Filter):
    """Replace query-string values in a record's message and arguments with REDACTED."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        return True


def install_redaction(names: Sequence[str] = URL_LOGGERS) -> None:
    """Attach one RedactQuery to each logger in `names` (once)."""
    for name in names:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactQuery) for f in logger.filters):
            logger.addFilter(RedactQuery())
