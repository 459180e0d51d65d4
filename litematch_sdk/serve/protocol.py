"""uvicorn's h11 protocol with what uvicorn lacks against slow or piled-up connections.

uvicorn (0.58) has no timeout for reading a request head: a socket that sends
``GET / HTTP/1.1\\r\\nHost: x\\r\\n`` and then nothing holds its connection forever, and 1,100 of them
made /healthz time out. `protocol_class` builds a subclass of
``uvicorn.protocols.http.h11_impl.H11Protocol`` that

* gives every connection `header_timeout_s` to deliver a complete request head, counted from the
  moment it starts waiting for one (its opening, or the end of its previous response); a
  connection that has sent part of a head then gets a 408, one that has sent nothing is closed;
* keeps at most `max_connections` open: one more evicts the connection that has waited longest
  for its head (so a slow-header flood churns among its own sockets while a real client gets in),
  or, when every open connection is busy with a request, is answered 503 with Retry-After and
  closed;
* logs these closures through uvicorn's "uvicorn.error" logger, which `install_log_rate` limits
  per message, so a flood writes a few lines per window instead of one per connection.

Only attributes of uvicorn 0.58's H11Protocol and h11 0.16's Connection that the subclass reads
are used: ``conn`` (their_state, trailing_data, send), ``transport``, ``loop``, ``logger``,
``connection_made`` / ``connection_lost`` / ``handle_events`` / ``on_response_complete``.
"""
from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections import OrderedDict
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

#: Per message template: this many records per window pass, then one summary when the window ends.
LOG_BURST = 5
LOG_WINDOW_S = 10.0


def _raw_response(status: str, code: str, message: str, extra: str = "") -> bytes:
    body = json.dumps({"error": {"code": code, "message": message}}, separators=(",", ":")).encode()
    head = (f"HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {len(body)}\r\n"
            f"{extra}connection: close\r\n\r\n")
    return head.encode("ascii") + body


class GuardedH11Protocol(H11Protocol):
    """H11Protocol with a request-head timeout and a connection cap; see the module docstring.

    The limits and the registry of live connections are class attributes of the subclass that
    `protocol_class` makes for one server, so they are shared by that server's connections only.
    """

    header_timeout_s: float = 10.0
    max_connections: int = 256
    #: connections open and not yet closed by us (uvicorn's own set keeps them until connection_lost)
    live: set[GuardedH11Protocol]
    #: connections waiting for a request head, oldest first
    waiting: OrderedDict[GuardedH11Protocol, None]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._head_timer: asyncio.TimerHandle | None = None

    # ---------------------------------------------------------------- uvicorn's protocol interface

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self.live.add(self)
        if len(self.live) > self.max_connections:
            victim = next(iter(self.waiting), None)
            if victim is None:
                self.logger.warning("refused a connection: %d connections are busy with requests "
                                    "(--max-connections)", self.max_connections)
                self._close(_raw_response(
                    "503 Service Unavailable", "too_many_connections",
                    f"the server has {self.max_connections} connections busy (--max-connections); retry later",
                    "retry-after: 1\r\n"))
                return
            victim.logger.warning("closed the connection that waited longest for its request head: "
                                  "%d connections open (--max-connections)", self.max_connections)
            victim._close(None)
        self._watch()

    def connection_lost(self, exc: Exception | None) -> None:
        self._forget()
        super().connection_lost(exc)

    def handle_events(self) -> None:
        super().handle_events()
        self._watch()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._watch()

    # ---------------------------------------------------------------- the head timer

    def _watch(self) -> None:
        """Arm the head timer while the connection waits for a request head, cancel it otherwise."""
        if self.transport is None or self.transport.is_closing():
            self._forget()
            return
        if self.conn.their_state is h11.IDLE:
            if self._head_timer is None:
                self._head_timer = self.loop.call_later(self.header_timeout_s, self._head_timeout)
                self.waiting[self] = None
        elif self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None
            self.waiting.pop(self, None)

    def _head_timeout(self) -> None:
        self._head_timer = None
        started = bool(self.conn.trailing_data[0])
        self.logger.info("closed a connection that sent no complete request head within %g s (--header-timeout)",
                         self.header_timeout_s)
        self._close(_raw_response(
            "408 Request Timeout", "header_timeout",
            f"the request head did not arrive within {self.header_timeout_s:g} s (--header-timeout)")
            if started else None)

    def _forget(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None
        self.waiting.pop(self, None)
        self.live.discard(self)

    def _close(self, reply: bytes | None) -> None:
        """Close this connection now (it is waiting for a head, or was just opened): `reply` first."""
        self._forget()
        if self.transport.is_closing():
            return
        if reply is not None:
            self.transport.write(reply)
        try:
            self.conn.send(h11.ConnectionClosed())
        except h11.LocalProtocolError:
            pass
        self.transport.close()


def protocol_class(header_timeout_s: float, max_connections: int) -> type[GuardedH11Protocol]:
    """A GuardedH11Protocol subclass for one server: its limits and its own connection registry."""
    return type("LiteMatchH11Protocol", (GuardedH11Protocol,),
                {"header_timeout_s": float(header_timeout_s), "max_connections": int(max_connections),
                 "live": set(), "waiting": OrderedDict()})


class LogRate(logging.Filter):
    """Pass at most `burst` records per message template per `window_s` seconds; the first record
    after a window that dropped some says how many. Errors and records with a traceback always pass."""

    def __init__(self, burst: int = LOG_BURST, window_s: float = LOG_WINDOW_S):
        super().__init__()
        self.burst, self.window_s = burst, window_s
        self._lock = threading.Lock()
        self._seen: dict[tuple[int, str], list[float | int]] = {}     # key -> [window start, passed, dropped]

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.ERROR or record.exc_info:
            return True
        key = (record.levelno, str(record.msg))
        now = time.monotonic()
        with self._lock:
            state = self._seen.get(key)
            if state is None or now - state[0] >= self.window_s:
                dropped = int(state[2]) if state else 0
                self._seen[key] = [now, 1, 0]
                if len(self._seen) > 1000:                                  # templates, not values: stays small
                    self._seen = {key: self._seen[key]}
                if dropped:
                    record.msg = f"{record.getMessage()} (and {dropped} more like it in the last " \
                                 f"{self.window_s:g} s, not logged)"
                    record.args = ()
                return True
            if state[1] < self.burst:
                state[1] += 1
                return True
            state[2] += 1
            return False


def install_log_rate(logger_name: str = "uvicorn.error") -> LogRate:
    """Attach one LogRate to the logger (once: a second call returns the first)."""
    logger = logging.getLogger(logger_name)
    for f in logger.filters:
        if isinstance(f, LogRate):
            return f
    f = LogRate()
    logger.addFilter(f)
    return f
