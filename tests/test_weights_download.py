"""Downloading a released checkpoint into the cache: verified, atomic, with URL fall-back and offline mode."""
from __future__ import annotations

import http.server
import threading
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import torch.nn as nn

from helpers import released, weights_fixtures
from litematch_sdk.weights import WeightsError, cache_path, fetch, load_model, resolve

env, base_ckpt = weights_fixtures()      # the sandboxed manifest and home (autouse), the tiny base checkpoint


def outputs(model: nn.Module) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        return model(torch.rand(1, 3, 32, 64, generator=g) * 255, torch.rand(1, 3, 32, 64, generator=g) * 255)


class _Handler(http.server.BaseHTTPRequestHandler):
    routes: dict[str, tuple[bytes, int]]        # path -> (body announced in Content-Length, bytes sent)
    hits: list[str]

    def do_GET(self) -> None:                   # noqa: N802 (http.server's name)
        self.hits.append(self.path)
        if self.path not in self.routes:
            self.send_error(404)
            return
        body, sent = self.routes[self.path]
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body[:sent])
        self.close_connection = True

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def server(monkeypatch: pytest.MonkeyPatch) -> Iterator[SimpleNamespace]:
    """An HTTP server on 127.0.0.1 (free port) whose routes the test sets."""
    monkeypatch.setattr(fetch, "TIMEOUT_S", 5.0)
    handler = type("Handler", (_Handler,), {"routes": {}, "hits": []})
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, args=(0.01,), daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{httpd.server_address[1]}"
    yield SimpleNamespace(routes=handler.routes, hits=handler.hits, url=lambda p: base + p)
    httpd.shutdown()
    httpd.server_close()


def test_download_into_cache_then_reuse(base_ckpt: Path, server: SimpleNamespace) -> None:
    data = base_ckpt.read_bytes()
    server.routes["/tiny.pt"] = (data, len(data))
    entry = released(base_ckpt, "tiny", urls=(server.url("/tiny.pt"),))
    path = resolve("tiny")
    assert path == cache_path(entry) and path.read_bytes() == data
    assert not path.with_name(path.name + ".part").exists()
    model, info = load_model("tiny")
    assert info.path == path and server.hits == ["/tiny.pt"]          # second use: no new request
    assert torch.equal(outputs(model), outputs(load_model(base_ckpt)[0]))


@pytest.mark.parametrize("fault", ["closed early", "wrong bytes", "not found"])
def test_failed_download_leaves_no_cache_file(base_ckpt: Path, server: SimpleNamespace, fault: str) -> None:
    data = base_ckpt.read_bytes()
    route = {"closed early": (data, len(data) // 3), "wrong bytes": (data[::-1], len(data))}.get(fault)
    if route:
        server.routes["/bad.pt"] = route
    entry = released(base_ckpt, "tiny", urls=(server.url("/bad.pt"),))
    with pytest.raises(WeightsError, match="could not download checkpoint 'tiny': http://127.0.0.1") as e:
        resolve("tiny")
    assert str(cache_path(entry)) in str(e.value) and entry["sha256"] in str(e.value)
    assert not cache_path(entry).parent.exists() or list(cache_path(entry).parent.iterdir()) == []


def test_download_falls_back_to_the_next_url(base_ckpt: Path, server: SimpleNamespace) -> None:
    data = base_ckpt.read_bytes()
    server.routes["/short.pt"] = (data, 1000)
    server.routes["/good.pt"] = (data, len(data))
    released(base_ckpt, "tiny", urls=(server.url("/short.pt"), server.url("/good.pt")))
    assert resolve("tiny").read_bytes() == data
    assert server.hits == ["/short.pt", "/good.pt"]


def test_offline_mode_says_where_to_put_the_file(base_ckpt: Path, server: SimpleNamespace,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    url = server.url("/tiny.pt")
    entry = released(base_ckpt, "tiny", urls=(url,))
    monkeypatch.setenv("LITEMATCH_OFFLINE", "1")
    with pytest.raises(WeightsError) as e:
        resolve("tiny")
    msg = str(e.value)
    assert "LITEMATCH_OFFLINE forbids downloading" in msg and f"put the file at {cache_path(entry)}" in msg
    assert f"sha256 {entry['sha256']}, {entry['size_bytes']} bytes" in msg and url in msg
    assert server.hits == []


def test_entry_without_urls_says_where_to_put_the_file(base_ckpt: Path) -> None:
    entry = released(base_ckpt, "tiny")
    with pytest.raises(WeightsError, match=f"lists no download URL; put the file at {cache_path(entry)}"):
        resolve("tiny")
