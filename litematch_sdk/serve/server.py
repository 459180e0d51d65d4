"""Run an app under uvicorn with the settings' host and port, loopback unless told otherwise."""
from __future__ import annotations

import uvicorn
from fastapi import FastAPI

from .protocol import install_log_rate, protocol_class
from .security import install_redaction
from .settings import ServeSettings

#: Seconds uvicorn waits after SIGTERM/Ctrl-C for requests in flight, beyond the request timeout.
SHUTDOWN_GRACE_S = 5.0
EXPOSED_WARNING = ("serving on {host}, which other machines can reach, without an API key: anyone who can "
                   "connect can use this server; set --api-key or LITEMATCH_API_KEY, or bind to 127.0.0.1")


def uvicorn_config(app: FastAPI, settings: ServeSettings, log_level: str = "info") -> uvicorn.Config:
    """uvicorn's config: one process (the models live in it), graceful shutdown that outlasts a request,
    h11 with a request-head timeout and a connection cap (serve.protocol), per-message log rate,
    query strings redacted from the log (serve.security).

    uvicorn's own `limit_concurrency` does not cap connections (it answers a request 503 once that
    many are open, after accepting and keeping them all); the protocol caps them at
    `max_connections`, and `limit_concurrency` = twice that only bounds request tasks, which can
    outlive their connection, so a request admitted under the cap never gets uvicorn's 503.
    """
    config = uvicorn.Config(app, host=settings.host, port=settings.port, workers=1, log_level=log_level,
                            timeout_graceful_shutdown=int(settings.timeout_s + SHUTDOWN_GRACE_S),
                            server_header=False, proxy_headers=False,
                            http=protocol_class(settings.header_timeout_s, settings.max_connections),
                            limit_concurrency=2 * settings.max_connections)
    install_log_rate()          # after Config, which configures uvicorn's loggers
    install_redaction()         # query-string values (a key pasted into a URL) never reach a log line
    return config


def exposure_warning(settings: ServeSettings) -> str | None:
    """The warning for a non-loopback bind without an API key, or None."""
    if settings.loopback or settings.api_key is not None:
        return None
    return EXPOSED_WARNING.format(host=settings.host)


def serve(app: FastAPI, settings: ServeSettings, log_level: str = "info") -> None:
    """Serve `app` until SIGINT/SIGTERM; requests in flight finish before it returns."""
    uvicorn.Server(uvicorn_config(app, settings, log_level)).run()
