"""`litematch serve` against a hostile page or a careless client: a key in the URL is refused with
the header to use and never reaches a log line, a foreign Host header (DNS rebinding) is refused,
and every response, static files and errors included, carries nosniff and the page's CSP.
"""
from __future__ import annotations

import logging

import pytest

pytest.importorskip("fastapi", reason="needs the serve extra")
import httpx  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from helpers import GatedBackend, Running  # noqa: E402
from litematch_sdk import StereoMatcher  # noqa: E402
from litematch_sdk.serve import ServeSettings, create_app  # noqa: E402
from litematch_sdk.serve.security import CSP, redact  # noqa: E402

pytestmark = [pytest.mark.usefixtures("isolated_home")]
KEY = "s3cret-" + "k" * 20


def client(base_url: str = "http://127.0.0.1", **settings: object) -> TestClient:
    backend = GatedBackend()
    backend.gate.set()
    app = create_app({"gated": StereoMatcher.from_backend(backend, model="gated")}, ServeSettings(**settings))
    return TestClient(app, base_url=base_url, raise_server_exceptions=False)


def error(r: httpx.Response, status: int, code: str) -> str:
    assert r.status_code == status, r.text
    assert r.json()["error"]["code"] == code
    return r.json()["error"]["message"]


# --------------------------------------------------------------------------- API key in the URL

def test_a_key_in_the_query_string_is_refused_naming_the_header() -> None:
    with client(api_key=KEY) as c:
        message = error(c.get(f"/v1/models?api_key={KEY}"), 401, "unauthorized")
        assert "query string" in message and "Authorization: Bearer KEY" in message and "X-API-Key" in message
        assert KEY not in message
        assert "query string" in error(c.get(f"/metrics?token={KEY}"), 401, "unauthorized")
        assert "missing" in error(c.get("/v1/models?page=2"), 401, "unauthorized")   # not a key's name
        assert c.get("/v1/models", headers={"X-API-Key": KEY}).status_code == 200


class Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def test_a_key_in_the_query_string_never_reaches_the_access_log() -> None:
    srv = Running(api_key=KEY)                  # uvicorn's log config replaces handlers: add ours after it
    logger, lines = logging.getLogger("uvicorn.access"), Lines()
    level = logger.level
    logger.addHandler(lines)
    logger.setLevel(logging.INFO)               # Running logs warnings only
    try:
        for url in (f"/v1/models?api_key={KEY}", f"/healthz?x=1&key={KEY}", f"/nowhere?token={KEY}#frag"):
            httpx.get(srv.url + url, timeout=5)
    finally:
        srv.stop()
        logger.removeHandler(lines)
        logger.setLevel(level)
    assert len(lines.lines) == 3, lines.lines
    assert not any(KEY in line for line in lines.lines)
    assert '"GET /v1/models?api_key=REDACTED HTTP/1.1" 401' in lines.lines[0]
    assert "/healthz?x=REDACTED&key=REDACTED" in lines.lines[1]


def test_redact_keeps_what_is_not_a_query() -> None:
    assert redact("GET /v1/models HTTP/1.1") == "GET /v1/models HTTP/1.1"
    assert redact('"GET /a?k=v&flag&b=%20x HTTP/1.1"') == '"GET /a?k=REDACTED&flag&b=REDACTED HTTP/1.1"'


# --------------------------------------------------------------------------- Host allow-list

def test_a_loopback_server_answers_to_loopback_names_only() -> None:
    with client() as c:
        for host in ("localhost:8000", "127.0.0.1", "[::1]:8000", "LOCALHOST"):
            assert c.get("/healthz", headers={"Host": host}).status_code == 200, host
        for host in ("attacker.example", "attacker.example:8000", "127.0.0.1.attacker.example", ""):
            message = error(c.get("/healthz", headers={"Host": host}), 400, "untrusted_host")
            assert "--allowed-host" in message and "localhost" in message
        r = c.post("/v1/disparity", headers={"Host": "rebound.example"}, files={"left": ("l.png", b"x")})
        error(r, 400, "untrusted_host")                                   # before any upload is parsed


def test_allowed_host_names_the_hosts_of_an_exposed_server() -> None:
    with client(host="0.0.0.0", allowed_hosts=("cam.lan", "*.robots.lan")) as c:
        assert c.get("/healthz", headers={"Host": "cam.lan:8000"}).status_code == 200
        assert c.get("/healthz", headers={"Host": "arm.robots.lan"}).status_code == 200
        error(c.get("/healthz", headers={"Host": "localhost"}), 400, "untrusted_host")
    with client(host="0.0.0.0") as c:                                     # no list: any host, as before
        assert c.get("/healthz", headers={"Host": "anything.example"}).status_code == 200
    assert ServeSettings(host="::1").hosts == ("localhost", "127.0.0.1", "::1")
    for bad in ("", "a.*.lan", "*lan"):
        with pytest.raises(ValueError, match="not a host name or pattern"):
            ServeSettings(allowed_hosts=(bad,))


def test_the_cli_passes_allowed_host() -> None:
    from click.testing import CliRunner

    from litematch_sdk.cli import main

    r = CliRunner().invoke(main, ["serve", "--allowed-host", "a.*.lan", "--random-weights"])
    assert r.exit_code == 2 and "not a host name or pattern" in r.output


# --------------------------------------------------------------------------- headers on every response

def test_every_response_carries_nosniff_and_the_csp() -> None:
    with client(api_key=KEY) as c:
        answers = {"page": c.get("/"), "static": c.get("/static/app.js"), "json": c.get("/healthz"),
                   "401": c.get("/v1/models"), "404": c.get("/static/nothing.js"), "405": c.delete("/healthz"),
                   "host": c.get("/healthz", headers={"Host": "evil.example"})}
        for what, r in answers.items():
            assert r.headers.get("x-content-type-options") == "nosniff", what
            assert r.headers.get("content-security-policy") == CSP, what
            assert r.headers.get("referrer-policy") == "no-referrer", what
        assert answers["static"].status_code == 200 and answers["404"].status_code == 404
