"""`served`: a `litematch serve` subprocess on a free 127.0.0.1 port (loopback only), ready before it
yields; the serve benchmarks and the page screenshot script run their server through it."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager

HOST = "127.0.0.1"          # loopback only, by design


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def wait_ready(url: str, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the server exited with {proc.returncode} before it was ready")
        try:
            with urllib.request.urlopen(f"{url}/readyz", timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, OSError):       # not listening yet, or 503 while loading
            pass
        time.sleep(0.2)
    raise SystemExit(f"the server was not ready within {timeout_s:g} s")


@contextmanager
def served(serve_args: list[str], *, threads: int = 1, ready_timeout_s: float = 180.0
           ) -> Iterator[tuple[subprocess.Popen, str]]:
    """Run ``litematch serve --host 127.0.0.1 --port FREE *serve_args``; yields (process, base url).

    On exit the server gets SIGTERM (graceful shutdown) and is killed if it has not stopped in 60 s.
    """
    port = free_port()
    cmd = [sys.executable, "-c", "from litematch_sdk.cli import main; main()", "serve", "--host", HOST,
           "--port", str(port), "--threads", str(threads), *serve_args]
    proc = subprocess.Popen(cmd, env={**os.environ, "OMP_NUM_THREADS": str(threads)})
    url = f"http://{HOST}:{port}"
    try:
        wait_ready(url, proc, ready_timeout_s)
        yield proc, url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
