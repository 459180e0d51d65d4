"""The browser page of `litematch serve` in a real browser: Debian's chromium driven by playwright
against a `litematch serve` subprocess on a free loopback port (the tiny checkpoint of
conftest.py, torch, one thread). The test uploads the sample pair, waits for the picture, screenshots the page into its
tmp dir, and checks the picture and every number the page shows against the API's own answer.

It skips, saying why, only where the browser cannot be had: playwright not installed (the test
extra installs it), no chromium (``apt-get install chromium``; `.ci/run` installs it), or a chromium
that does not start here. Playwright never downloads a browser: it is given the system's.
"""
from __future__ import annotations

import base64
import io
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="needs the serve extra")
import httpx  # noqa: E402
from PIL import Image  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "examples" / "data"
CHROMIUM = os.environ.get("LITEMATCH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = pytest.mark.usefixtures("isolated_home")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def browser() -> Iterator[object]:
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (the test extra "
                                                                 "installs it: pip install -e '.[test]')")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        found = shutil.which("chromium")
        pytest.skip(f"no chromium at {CHROMIUM} (apt-get install chromium; .ci/run installs it"
                    + (f"; one is at {found}: set LITEMATCH_CHROMIUM" if found else "") + ")")
    with sync_api.sync_playwright() as p:
        try:
            b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True, timeout=20_000)
        except sync_api.Error as e:
            pytest.skip(f"chromium at {CHROMIUM} does not start here: {str(e).splitlines()[0]}")
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def server(tiny_ckpt: Path, tmp_path: Path) -> Iterator[str]:
    """`litematch serve` of the tiny checkpoint on a free loopback port; its URL once ready."""
    port = _free_port()
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "litematch_sdk.cli", "serve", "--model", str(tiny_ckpt),
                                 "--backend", "torch", "--host", "127.0.0.1", "--port", str(port), "--threads", "1"],
                                stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
                                env={**os.environ, "OMP_NUM_THREADS": "1",
                                     "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])})
    url = f"http://127.0.0.1:{port}"
    try:
        end = time.monotonic() + 60
        while True:
            assert proc.poll() is None, log.read_text()
            try:
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < end, "the server was not ready in 60 s:\n" + log.read_text()
            time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


def _png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def test_the_page_computes_the_sample_pair_in_chromium(browser: object, server: str, tmp_path: Path) -> None:
    page = browser.new_page(viewport={"width": 1400, "height": 1100})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server, timeout=15_000)
    page.wait_for_selector("#model option", state="attached", timeout=15_000)          # /v1/models answered
    assert page.locator("#model").input_value() == "tiny"
    page.set_input_files("#left", str(SAMPLE / "left.png"))
    page.set_input_files("#right", str(SAMPLE / "right.png"))
    page.click("#run")
    # functions, not expression strings: the page's CSP (default-src 'self') forbids eval, which
    # playwright would use for a string
    page.wait_for_function("() => ['done', 'error'].includes(document.getElementById('status').textContent) || "
                           "document.getElementById('status').className === 'error'", timeout=30_000)
    assert page.text_content("#status") == "done", page.text_content("#status")
    page.wait_for_function("() => document.getElementById('disparity').complete && "
                           "document.getElementById('disparity').naturalWidth > 0", timeout=10_000)
    shot = tmp_path / "page.png"
    page.screenshot(path=str(shot), full_page=True)
    disparity_shot = _png(page.locator("#disparity").screenshot())
    assert errors == []

    # the picture: the page shows a real disparity image (many colours, not one flat tile) ...
    page_img = np.asarray(Image.open(shot).convert("RGB"))
    assert page_img.shape[0] > 400 and page_img.shape[1] >= 1000
    assert disparity_shot.shape[0] > 100 and len(np.unique(disparity_shot.reshape(-1, 3), axis=0)) > 50
    assert disparity_shot.std() > 10
    src = page.get_attribute("#disparity", "src")
    assert src.startswith("data:image/png;base64,")
    shown = _png(base64.b64decode(src.split(",", 1)[1]))

    # ... the one the API returns for the same request, and the numbers the page prints are the API's
    with open(SAMPLE / "left.png", "rb") as lf, open(SAMPLE / "right.png", "rb") as rf:
        r = httpx.post(f"{server}/v1/disparity", timeout=60,
                       files={"left": ("left.png", lf, "image/png"), "right": ("right.png", rf, "image/png")},
                       data={"model": "tiny", "output": "json", "colorbar": "true", "confidence": "true"})
    assert r.status_code == 200, r.text
    api = r.json()
    np.testing.assert_array_equal(shown, _png(base64.b64decode(api["disparity_png"])))
    assert shown.shape[1] == api["width"] and shown.shape[0] > api["height"]          # the colour bar is below
    assert len(np.unique(shown[:api["height"]].reshape(-1, 3), axis=0)) > 20          # a map, not a flat tile
    rng = api["range"]
    assert page.text_content("#range") == f"{rng['vmin']:.1f} – {rng['vmax']:.1f} px ({rng['cmap']})"
    assert page.text_content("#conf-mean") == f"{api['confidence_mean']:.3f}"
    facts = dict(zip(page.locator("#facts dt").all_text_contents(), page.locator("#facts dd").all_text_contents()))
    assert facts["valid pixels"] == f"{100 * api['valid_share']:.1f} %"
    net_h, net_w = api["network_size"]
    assert facts["size"] == f"{api['width']}×{api['height']} (network {net_w}×{net_h})"
    assert facts["backend"] == f"{api['backend']} on {api['device']}" and facts["model"].startswith("tiny (base")
    assert facts["weights"] == api["weights_sha256"][:16] and len(facts["weights"]) == 16
    assert not page.is_visible("#untrained")                    # A checkpoint, not --random-weights
