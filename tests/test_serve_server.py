"""`litematch serve` on a real uvicorn, loopback only: graceful shutdown, clients that leave, slow
uploads, and the CLI end to end (start, ready, predict, SIGTERM, clean shutdown).

The in-process servers listen on a socket bound here to 127.0.0.1 port 0; the CLI one on a free
loopback port. Nothing binds any other address.
"""
from __future__ import annotations

import io
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="needs the serve extra")
import httpx  # noqa: E402
from click.testing import CliRunner  # noqa: E402

from helpers import Running, files, pair, wait_for  # noqa: E402
from litematch_sdk.cli import main  # noqa: E402
from litematch_sdk.serve import ServeSettings  # noqa: E402
from litematch_sdk.serve.server import exposure_warning, uvicorn_config  # noqa: E402

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]


@pytest.fixture
def running(request: pytest.FixtureRequest) -> Iterator[Callable[..., Running]]:
    servers: list[Running] = []

    def start(**settings: object) -> Running:
        servers.append(Running(**settings))
        return servers[-1]

    yield start
    for s in servers:
        s.stop()


def post(url: str, results: list, **data: str) -> None:
    results.append(httpx.post(f"{url}/v1/disparity", files=files(*pair()), data=data, timeout=20))


def raw_request(url: str) -> tuple[bytes, bytes]:
    """The head and body bytes of a multipart POST of a pair, for a raw socket."""
    req = httpx.Request("POST", f"{url}/v1/disparity", files=files(*pair()))
    body = req.read()
    head = "".join(f"{k}: {v}\r\n" for k, v in req.headers.items())
    return f"POST /v1/disparity HTTP/1.1\r\n{head}\r\n".encode(), body


def test_shutdown_finishes_the_request_in_flight(running: Callable[..., Running]) -> None:
    srv = running()
    results: list[httpx.Response] = []
    client = threading.Thread(target=post, args=(srv.url, results))
    client.start()
    assert srv.backend.started.acquire(timeout=10)
    srv.server.should_exit = True                          # what SIGTERM / Ctrl-C do
    time.sleep(0.3)
    assert client.is_alive() and srv.thread.is_alive()     # waiting for the request in flight
    srv.backend.gate.set()
    client.join(10)
    srv.thread.join(10)
    assert [r.status_code for r in results] == [200] and not srv.thread.is_alive()


def test_client_leaving_the_queue_frees_its_slot(running: Callable[..., Running]) -> None:
    """workers=1, queue=1: A runs; B waits, then hangs up; C takes B's slot instead of a 503."""
    srv = running(workers=1, queue=1)
    results: list[httpx.Response] = []
    a = threading.Thread(target=post, args=(srv.url, results))
    a.start()
    assert srv.backend.started.acquire(timeout=10)
    head, body = raw_request(srv.url)
    b = socket.create_connection(("127.0.0.1", srv.port))
    b.sendall(head + body)
    wait_for(lambda: srv.stats()["waiting"] == 1, "B to queue")
    b.close()
    wait_for(lambda: srv.stats()["waiting"] == 0, "B's slot to free")
    c = threading.Thread(target=post, args=(srv.url, results))
    c.start()
    wait_for(lambda: srv.stats()["waiting"] == 1, "C to queue")
    srv.backend.gate.set()
    a.join(10), c.join(10)
    assert [r.status_code for r in results] == [200, 200] and srv.backend.runs == 2     # B never ran


def test_upload_cut_off_or_too_slow_takes_no_slot(running: Callable[..., Running]) -> None:
    srv = running(timeout_s=0.5)
    srv.backend.gate.set()
    head, body = raw_request(srv.url)
    with socket.create_connection(("127.0.0.1", srv.port)) as cut:      # hangs up mid-upload
        cut.sendall(head + body[: len(body) // 2])
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as slow:   # stalls mid-upload
        slow.sendall(head + body[: len(body) // 2])
        reply = b""
        while not reply.endswith(b"}}") and (chunk := slow.recv(65536)):    # up to the end of the JSON
            reply += chunk
        reply = reply.decode()
    assert reply.startswith("HTTP/1.1 408") and '"code":"request_timeout"' in reply and "--timeout" in reply
    stats = srv.stats()
    assert (stats["running"], stats["waiting"], srv.backend.runs) == (0, 0, 0)
    results: list[httpx.Response] = []
    post(srv.url, results)
    assert results[0].status_code == 200


def test_work_whose_client_has_gone_stops(running: Callable[..., Running], monkeypatch: pytest.MonkeyPatch) -> None:
    """After the 504, the running job stops at its next stage: the network's result is never encoded."""
    import litematch_sdk.serve.app as app_module

    rendered: list[str] = []
    real = app_module.render
    monkeypatch.setattr(app_module, "render", lambda name, *a, **kw: (rendered.append(name), real(name, *a, **kw))[1])
    srv = running(timeout_s=0.5)
    results: list[httpx.Response] = []
    post(srv.url, results)
    assert results[0].status_code == 504
    srv.backend.gate.set()
    wait_for(lambda: srv.stats()["running"] == 0, "the abandoned job to end")
    assert srv.backend.runs == 1 and rendered == []
    post(srv.url, results)
    assert results[1].status_code == 200 and rendered == ["gated"]


# --------------------------------------------------------------------------- slow headers, connection cap

def read_to_close(sock: socket.socket, deadline: float) -> bytes | None:
    """What the server sent before closing, or None if it did not close by `deadline`."""
    out = b""
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            return None
        except ConnectionResetError:
            return out
        if not chunk:
            return out
        out += chunk
    return None


class Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def test_slow_headers_time_out_and_cannot_crowd_out_probes(running: Callable[..., Running]) -> None:
    """40 sockets that never finish their headers (and one that sends nothing) against a cap of 16
    and a 1 s head timeout: /healthz answers at once, the oldest are closed as newer ones come, the
    rest get 408 after the timeout (the silent one just closes), and the log has a few lines."""
    from litematch_sdk.serve.protocol import LOG_BURST

    srv = running(header_timeout_s=1.0, max_connections=16)
    log = Records()
    logging.getLogger("uvicorn.error").addHandler(log)
    socks: list[socket.socket] = []
    try:
        start = time.monotonic()
        for _ in range(40):
            socks.append(socket.create_connection(("127.0.0.1", srv.port), timeout=5))
            socks[-1].sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")      # never ends
        socks.append(socket.create_connection(("127.0.0.1", srv.port), timeout=5))     # sends nothing
        opened = time.monotonic() - start
        t0 = time.monotonic()
        r = httpx.get(f"{srv.url}/healthz", timeout=2)
        assert r.status_code == 200 and time.monotonic() - t0 < 1.0
        deadline = time.monotonic() + 1.0 + 3.0
        replies = [read_to_close(s, deadline) for s in socks]
        done = time.monotonic() - start
    finally:
        logging.getLogger("uvicorn.error").removeHandler(log)
        for s in socks:
            s.close()
    assert None not in replies, "a half-open connection outlived the head timeout"
    timed_out = [r for r in replies if r]
    assert all(r.startswith(b"HTTP/1.1 408") and b'"code":"header_timeout"' in r for r in timed_out)
    assert replies[-1] == b"" and 1 <= len(timed_out) <= 16 and done >= 1.0
    if opened < 0.5:                                   # none could time out before the cap evicted it
        assert len(timed_out) <= 15 and replies[:20] == [b""] * 20
    wait_for(lambda: not srv.server.server_state.connections, "every connection to be closed")
    evicted = [m for m in log.messages if m.startswith("closed the connection that waited longest")]
    assert 1 <= len(evicted) <= LOG_BURST + 1          # 25 evictions, a few lines


def test_slow_but_timely_headers_and_keep_alive(running: Callable[..., Running]) -> None:
    """A head in two parts within the timeout is served; on the kept-alive connection the next
    head's clock starts at the response, and a partial one then gets 408."""
    srv = running(header_timeout_s=1.0)
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        time.sleep(0.5)
        s.sendall(b"\r\n")
        reply = b""
        while not reply.endswith(b'{"status":"ok"}'):
            reply += s.recv(65536)
        assert reply.startswith(b"HTTP/1.1 200")
        t0 = time.monotonic()
        s.sendall(b"GET /healthz HTTP/1.1\r\n")
        reply = read_to_close(s, time.monotonic() + 4)
    assert reply is not None and reply.startswith(b"HTTP/1.1 408") and time.monotonic() - t0 >= 0.9


def test_connections_over_the_cap_while_all_are_busy_get_503(running: Callable[..., Running]) -> None:
    srv = running(max_connections=2)
    results: list[httpx.Response] = []
    clients = [threading.Thread(target=post, args=(srv.url, results)) for _ in range(2)]
    for c in clients:
        c.start()
    assert srv.backend.started.acquire(timeout=10)
    wait_for(lambda: len(srv.server.server_state.tasks) == 2, "both requests to be in")   # no probe gets in now
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        reply = read_to_close(s, time.monotonic() + 3)
    assert reply is not None and reply.startswith(b"HTTP/1.1 503") and b"retry-after: 1" in reply
    assert b'"code":"too_many_connections"' in reply and b"--max-connections" in reply
    srv.backend.gate.set()
    for c in clients:
        c.join(10)
    assert [r.status_code for r in results] == [200, 200]
    assert httpx.get(f"{srv.url}/healthz", timeout=2).status_code == 200


def test_log_rate_and_the_limits_settings() -> None:
    from litematch_sdk.serve.protocol import LogRate

    rate, passed = LogRate(burst=2, window_s=0.2), []
    for i in range(10):
        rec = logging.LogRecord("uvicorn.error", logging.WARNING, __file__, 1, "closed %s", (i,), None)
        if rate.filter(rec):
            passed.append(rec.getMessage())
    boom = logging.LogRecord("uvicorn.error", logging.ERROR, __file__, 1, "closed %s", (0,), None)
    assert passed == ["closed 0", "closed 1"] and rate.filter(boom)            # errors always pass
    time.sleep(0.25)
    rec = logging.LogRecord("uvicorn.error", logging.WARNING, __file__, 1, "closed %s", (10,), None)
    assert rate.filter(rec) and rec.getMessage() == "closed 10 (and 8 more like it in the last 0.2 s, not logged)"
    for bad in ({"header_timeout_s": 0}, {"header_timeout_s": float("inf")}, {"max_connections": 0}):
        with pytest.raises(ValueError):
            ServeSettings(**bad)
    from fastapi import FastAPI

    config = uvicorn_config(FastAPI(), ServeSettings(max_connections=8))
    assert config.limit_concurrency == 16 and config.http.max_connections == 8 and config.http.header_timeout_s == 10
    out = CliRunner().invoke(main, ["serve", "--help"]).output
    assert "--header-timeout" in out and "--max-connections" in out


# --------------------------------------------------------------------------- the CLI

def test_exposed_bind_without_key_warns() -> None:
    assert exposure_warning(ServeSettings()) is None
    assert exposure_warning(ServeSettings(host="::1")) is None
    assert exposure_warning(ServeSettings(host="0.0.0.0", api_key="x" * 16)) is None
    assert "without an API key" in exposure_warning(ServeSettings(host="0.0.0.0"))
    # the warning comes before the models load; a missing model then stops it before anything binds
    r = CliRunner().invoke(main, ["serve", "--host", "0.0.0.0", "--model", "missing.pt"])
    assert r.exit_code == 1 and "without an API key" in r.output and "missing.pt" in r.output


def test_cli_refuses_a_short_key_and_names_the_extra_when_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    r = CliRunner().invoke(main, ["serve", "--api-key", "short"])
    assert r.exit_code == 2 and "at least 16 characters" in r.output
    r = CliRunner().invoke(main, ["serve"], env={"LITEMATCH_API_KEY": "short"})     # the environment's key
    assert r.exit_code == 2 and "at least 16 characters" in r.output
    assert "--max-pixels" in CliRunner().invoke(main, ["serve", "--help"]).output
    for name in [m for m in sys.modules if m == "litematch_sdk.serve" or m.startswith("litematch_sdk.serve.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "fastapi", None)                     # as if not installed
    r = CliRunner().invoke(main, ["serve"])
    assert r.exit_code == 1 and "litematch-sdk[serve]" in r.output and "fastapi" in r.output


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cli_serves_and_stops_cleanly_on_sigterm(tiny_ckpt: Path, tmp_path: Path) -> None:
    port = free_port()
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-c", "from litematch_sdk.cli import main; main()", "serve",
                                 "--model", str(tiny_ckpt), "--backend", "torch", "--port", str(port),
                                 "--threads", "1"],
                                stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    url = f"http://127.0.0.1:{port}"
    try:
        def ready() -> bool:
            assert proc.poll() is None, log.read_text()
            try:
                return httpx.get(f"{url}/readyz", timeout=2).status_code == 200
            except httpx.TransportError:
                return False
        wait_for(ready, "the server to be ready", timeout=60)
        r = httpx.post(f"{url}/v1/disparity", files=files(*pair()), data={"output": "npy"}, timeout=30)
        assert r.status_code == 200 and r.headers["x-litematch-model"] == "tiny"
        assert np.isfinite(np.load(io.BytesIO(r.content))).any()
        proc.send_signal(signal.SIGTERM)
        # uvicorn shuts down gracefully, then re-raises the signal it caught (the Unix convention)
        assert proc.wait(30) == -signal.SIGTERM, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    text = log.read_text()
    assert "serving on http://127.0.0.1:" in text and "model tiny: base on torch" in text
    assert "Application shutdown complete" in text and "Traceback" not in text


# --------------------------------------------------------------------------- first requests to a fresh server

#: Clients that hit a fresh `serve --workers 2 --queue 2` together, and how long each may take.
FIRST_CLIENTS = 6
FIRST_DEADLINE_S = 20.0


@pytest.mark.parametrize("backend", ["torch", "onnxruntime", "openvino"])
def test_first_concurrent_requests_to_a_fresh_server_are_all_answered(backend: str, tiny_ckpt: Path,
                                                                      tmp_path: Path) -> None:
    """The load test: 6 clients' requests, sent together the moment a fresh `serve --workers 2`
    accepts connections, are each answered 200 or 503 (+ Retry-After) within the deadline, and the
    server then stops on SIGTERM. The graph backends serve a tiny echo graph (what hung was their
    binding's first inference, not the network); torch the tiny checkpoint."""
    pytest.importorskip(backend)
    if backend == "torch":
        model = tiny_ckpt
    else:
        from helpers import echo_graph
        model = echo_graph(tmp_path / "echo.onnx")
    port, log = free_port(), tmp_path / "serve.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-c", "from litematch_sdk.cli import main; main()", "serve",
                                 "--model", str(model), "--backend", backend, "--port", str(port), "--threads", "1",
                                 "--workers", "2", "--queue", "2"],
                                stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        def accepting() -> bool:                         # serve binds only once its models are loaded
            assert proc.poll() is None, log.read_text()
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return True
            except OSError:
                return False
        wait_for(accepting, "the server to accept connections", timeout=60)
        barrier, results = threading.Barrier(FIRST_CLIENTS), []

        def client() -> None:
            barrier.wait()
            t0 = time.monotonic()
            try:
                r = httpx.post(f"http://127.0.0.1:{port}/v1/disparity", files=files(*pair()), data={"output": "npy"},
                               timeout=FIRST_DEADLINE_S)
                results.append((r.status_code, r.headers.get("retry-after"), time.monotonic() - t0))
            except httpx.HTTPError as e:
                results.append((type(e).__name__, None, time.monotonic() - t0))
        clients = [threading.Thread(target=client, daemon=True) for _ in range(FIRST_CLIENTS)]
        for c in clients:
            c.start()
        for c in clients:
            c.join(FIRST_DEADLINE_S + 5)
        assert len(results) == FIRST_CLIENTS, f"{FIRST_CLIENTS - len(results)} clients got no answer: {results}"
        codes = sorted(str(code) for code, _, _ in results)
        assert set(codes) <= {"200", "503"} and codes.count("200") >= 2, (codes, log.read_text()[-3000:])
        assert all(after for code, after, _ in results if code == 503)
        assert max(t for _, _, t in results) < FIRST_DEADLINE_S
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == -signal.SIGTERM, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert "Traceback" not in log.read_text()
