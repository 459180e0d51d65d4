"""`litematch serve` through FastAPI's test client: results equal `predict` (disparity, and depth
through a rig), each bad input gets the right 4xx as JSON, the API key, the body and pixel
limits, a full queue answers 503, metrics.

A tiny random-init checkpoint written to a tmp dir stands in for trained weights, and a gated
backend (it waits for an event) makes "busy" deterministic without timing.
"""
from __future__ import annotations

import io
import struct
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

fastapi = pytest.importorskip("fastapi", reason="needs the serve extra")
from fastapi.testclient import TestClient  # noqa: E402

from helpers import GatedBackend, files, pair, png  # noqa: E402
from litematch_sdk import StereoMatcher  # noqa: E402
from litematch_sdk.io import read_pfm  # noqa: E402
from litematch_sdk.serve import ServeSettings, create_app, load_models  # noqa: E402
from litematch_sdk.serve.render import color_range, disparity_of  # noqa: E402
from litematch_sdk.weights import sha256_file  # noqa: E402

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]
KEY = "k" * 24


@pytest.fixture
def matcher(tiny_ckpt: Path) -> StereoMatcher:
    return StereoMatcher(tiny_ckpt, backend="torch")


def client(matchers: dict[str, StereoMatcher], rigs: dict | None = None, **settings: object) -> TestClient:
    return TestClient(create_app(matchers, ServeSettings(**settings), rigs), base_url="http://127.0.0.1",
                      raise_server_exceptions=False)


@pytest.fixture
def api(matcher: StereoMatcher) -> Iterator[TestClient]:
    with client({"tiny": matcher}) as c:
        yield c


# --------------------------------------------------------------------------- good requests

def test_npy_and_pfm_equal_predict_and_png_is_the_coloured_map(api: TestClient, matcher: StereoMatcher,
                                                               tmp_path: Path) -> None:
    left, right = pair()
    want = matcher.predict(left, right)
    r = api.post("/v1/disparity", files=files(left, right), data={"output": "npy"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    got = np.load(io.BytesIO(r.content))
    assert got.shape == (64, 96) and got.dtype == np.float32
    np.testing.assert_allclose(got, np.where(want.valid, want.disparity, np.inf), rtol=0, atol=1e-5)
    assert r.headers["x-litematch-model"] == "tiny" and r.headers["x-litematch-size"] == "96x64"
    assert r.headers["x-litematch-backend"] == "torch" and r.headers["x-litematch-random-init"] == "false"

    r = api.post("/v1/disparity", files=files(left, right), data={"output": "pfm"})
    (tmp_path / "served.pfm").write_bytes(r.content)
    np.testing.assert_array_equal(read_pfm(tmp_path / "served.pfm"), got)

    r = api.post("/v1/disparity", files=files(left, right))                      # default output: png
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    vmin, vmax = color_range(disparity_of(want))
    assert [float(v) for v in r.headers["x-litematch-range"].split(",")] == pytest.approx([vmin, vmax], abs=1e-3)
    shown = np.asarray(Image.open(io.BytesIO(r.content)))
    np.testing.assert_array_equal(shown, want.colorize("turbo", vmin=vmin, vmax=vmax))


def test_json_with_colorbar_and_confidence(api: TestClient, matcher: StereoMatcher) -> None:
    import base64

    left, right = pair()
    want = matcher.predict(left, right)
    r = api.post("/v1/disparity", files=files(left, right),
                 data={"output": "json", "colorbar": "true", "confidence": "true", "cmap": "viridis"})
    assert r.status_code == 200
    body = r.json()
    assert (body["model"], body["width"], body["height"], body["random_init"]) == ("tiny", 96, 64, False)
    assert body["weights_sha256"] == matcher.info["weights_sha256"] and body["range"]["cmap"] == "viridis"
    assert body["confidence_mean"] == pytest.approx(float(want.confidence.mean()), abs=1e-6)
    colored = np.asarray(Image.open(io.BytesIO(base64.b64decode(body["disparity_png"]))))
    assert colored.shape == (64 + 16 + 22, 96, 3)                     # map, bar, labels
    np.testing.assert_array_equal(colored[:64], want.colorize("viridis", vmin=body["range"]["vmin"],
                                                              vmax=body["range"]["vmax"]))
    conf = np.asarray(Image.open(io.BytesIO(base64.b64decode(body["confidence_png"]))))
    np.testing.assert_array_equal(conf, want.confidence_image())


def test_local_search_field_gives_the_sdk_option(api: TestClient, matcher: StereoMatcher) -> None:
    from litematch_sdk.runtime.options import PredictOptions

    left, right = pair()
    want = matcher.predict(left, right, PredictOptions(local_search=True))
    r = api.post("/v1/disparity", files=files(left, right), data={"output": "npy", "local_search": "true"})
    assert r.status_code == 200
    np.testing.assert_array_equal(np.load(io.BytesIO(r.content)), want.disparity)
    off = api.post("/v1/disparity", files=files(left, right), data={"output": "npy"})          # off by default
    np.testing.assert_array_equal(np.load(io.BytesIO(off.content)),
                                  matcher.predict(left, right, PredictOptions(local_search=False)).disparity)
    assert not np.array_equal(np.load(io.BytesIO(off.content)), want.disparity)


def test_models_health_ready_schema_and_page(api: TestClient, tiny_ckpt: Path) -> None:
    models = api.get("/v1/models").json()
    assert models["default"] == "tiny"
    assert models["models"] == [{"name": "tiny", "variant": "base", "iters": None, "sha256": sha256_file(tiny_ckpt),
                                 "backend": "torch", "device": "cpu", "precision": "f32", "random_init": False}]
    assert api.get("/healthz").json() == {"status": "ok"}
    ready = api.get("/readyz").json()
    assert ready["status"] == "ready" and ready["models"] == ["tiny"] and ready["capacity"] == 5
    schema = api.get("/v1/openapi.json").json()
    assert {"/v1/disparity", "/v1/models", "/healthz", "/readyz", "/metrics"} <= set(schema["paths"])
    page = api.get("/")
    assert page.status_code == 200 and "/static/app.js" in page.text
    assert "default-src 'self'" in page.headers["content-security-policy"]
    assert "http" not in page.text.replace("http-equiv", "")                    # no CDN: nothing off-server
    assert api.get("/static/app.js").status_code == 200 and api.get("/docs").status_code == 404


# --------------------------------------------------------------------------- bad input -> JSON 4xx

def error(r, status: int, code: str, *words: str) -> None:
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert err["code"] == code, err
    assert "Traceback" not in r.text
    for w in words:
        assert w in err["message"], err["message"]


def test_bad_inputs_get_the_right_4xx(api: TestClient) -> None:
    left, right = pair()
    post = lambda **kw: api.post("/v1/disparity", **kw)
    error(post(files={"left": files(left, right)["left"]}), 422, "invalid_request", "right")
    error(post(files=files(b"not an image", right)), 422, "invalid_image", "left", "PNG")
    error(post(files=files(left, b"")), 422, "invalid_image", "right", "empty")
    error(post(files=files(png(left)[:200], right)), 422, "invalid_image", "left", "corrupt")
    error(post(files=files(left, right[:, :80])), 422, "invalid_input", "80x64", "96x64")
    small = np.zeros((16, 96, 3), np.uint8)
    error(post(files=files(small, small)), 422, "invalid_input", "at least 32 px")
    error(post(files=files(left, right), data={"max_side": "20"}), 422, "invalid_input", "below the minimum")
    error(post(files=files(left, right), data={"scale": "0.5", "max_side": "64"}), 422, "invalid_option", "either")
    error(post(files=files(left, right), data={"scale": "-1"}), 422, "invalid_request", "scale")
    error(post(files=files(left, right), data={"output": "gif"}), 422, "invalid_request", "output")
    error(post(files=files(left, right), data={"model": "nope"}), 422, "unknown_model", "tiny")
    error(post(files=files(left, right), data={"iters": "8"}), 422, "invalid_option", "ir variant")
    error(post(files=files(left, right), data={"cmap": "rainbowz"}), 422, "invalid_option", "turbo")
    error(post(files=files(left, right), data={"confidence": "true"}), 422, "invalid_option", "output=json")
    error(api.get("/v1/nothing"), 404, "not_found")
    error(api.get("/v1/disparity"), 405, "method_not_allowed")


@pytest.mark.parametrize("case", ["grey left, RGB right", "16-bit PNGs"])
def test_uploads_follow_the_sdk_input_rules(api: TestClient, matcher: StereoMatcher, case: str) -> None:
    """The server hands decoded arrays to predict: a grey/RGB pair (hardening issue) is treated, or
    refused, exactly as predict treats it, and 16-bit PNGs keep their range."""
    left, right = pair()
    if case == "grey left, RGB right":
        left = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    else:
        left, right = (x.astype(np.uint16) * 257 + 3 for x in (left, right))
    enc = lambda x: cv2.imencode(".png", x if x.ndim == 2 else x[:, :, ::-1])[1].tobytes()
    r = api.post("/v1/disparity", files=files(enc(left), enc(right)), data={"output": "npy"})
    try:
        want = matcher.predict(left, right)
    except ValueError as e:
        error(r, 422, "invalid_input", str(e)[:40])
        return
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(np.load(io.BytesIO(r.content)), np.where(want.valid, want.disparity, np.inf),
                               atol=1e-5)


def claimed_size_png(width: int, height: int) -> bytes:
    """A 1x1 grey PNG whose header claims `width` x `height` (a decompression bomb's first bytes)."""
    data = bytearray(png(np.zeros((1, 1), np.uint8)))
    data[16:24] = struct.pack(">II", width, height)                  # IHDR width, height
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))  # IHDR CRC over type + fields
    return bytes(data)


def test_pixel_limits_refuse_before_decoding(matcher: StereoMatcher) -> None:
    """A PNG claiming 20000x20000 is refused from its header; the network size limit names --max-pixels."""
    bomb, big = claimed_size_png(20000, 20000), claimed_size_png(4000, 4000)
    backend = GatedBackend()
    gated = StereoMatcher.from_backend(backend, model="gated")
    with client({"gated": gated}, max_image_pixels=100 * 100, max_pixels=64 * 96) as c:
        error(c.post("/v1/disparity", files=files(bomb, bomb)), 422, "too_many_pixels", "--max-image-pixels")
        error(c.post("/v1/disparity", files=files(big, big)), 422, "too_many_pixels", "4000x4000 is 16000000")
        error(c.post("/v1/disparity", files=files(*pair(128, 96))), 422, "too_many_pixels", "96x128 is 12288",
              "--max-image-pixels")
        error(c.post("/v1/disparity", files=files(*pair(64, 96)), data={"scale": "2"}), 422, "too_many_pixels",
              "192x128", "--max-pixels", "max_side")
    assert backend.runs == 0


def test_pixels_decoded_per_request_are_bounded_from_the_headers() -> None:
    """A 4000x4000 pair (a few KB as PNGs; 15 s and +560 MB to decode and answer on 2 cores even
    with max_side=128) passes the per-image limit but not the request's, from its headers."""
    backend = GatedBackend()
    gated = StereoMatcher.from_backend(backend, model="gated")
    big = claimed_size_png(4000, 4000)
    with client({"gated": gated}) as c:
        error(c.post("/v1/disparity", files=files(big, big), data={"max_side": "128"}), 422, "too_many_pixels",
              "32000000 pixels", "--max-request-pixels")
        assert c.get("/v1/models").json()["limits"]["max_request_pixels"] == 16_000_000
    with client({"gated": gated}, max_request_pixels=2 * 64 * 96 - 1) as c:
        error(c.post("/v1/disparity", files=files(*pair(64, 96))), 422, "too_many_pixels", "12288")
    assert backend.runs == 0


def test_body_limit_is_413_before_parsing(api: TestClient, matcher: StereoMatcher) -> None:
    left, right = pair()
    with client({"tiny": matcher}, max_body_bytes=4096) as c:
        big = np.random.default_rng(0).integers(0, 256, (64, 96, 3), dtype=np.uint8)
        error(c.post("/v1/disparity", files=files(big, big)), 413, "body_too_large", "4096 bytes", "--max-body-mb")

        def chunks() -> Iterator[bytes]:                 # no Content-Length: counted as it streams
            for _ in range(10):
                yield b"x" * 1000
        r = c.post("/v1/disparity", content=chunks(), headers={"content-type": "multipart/form-data; boundary=b"})
        error(r, 413, "body_too_large", "4096 bytes")
        assert c.post("/v1/disparity", files=files(left[:32, :32], right[:32, :32])).status_code == 200


def test_api_key_401_costs_no_inference() -> None:
    backend = GatedBackend()
    backend.gate.set()
    gated = StereoMatcher.from_backend(backend, model="gated")
    with client({"gated": gated}, api_key=KEY) as c:
        for headers in ({}, {"Authorization": "Bearer wrong-key-wrong-key"}, {"X-API-Key": KEY[:-1]}):
            r = c.post("/v1/disparity", files=files(*pair()), headers=headers)
            error(r, 401, "unauthorized", "API key")
            assert r.headers["www-authenticate"] == "Bearer"
        error(c.get("/v1/models"), 401, "unauthorized")
        error(c.get("/metrics"), 401, "unauthorized")
        assert backend.runs == 0
        assert c.get("/healthz").status_code == 200 and c.get("/readyz").status_code == 200
        assert c.get("/").status_code == 200
        for headers in ({"Authorization": f"Bearer {KEY}"}, {"X-API-Key": KEY}):
            assert c.post("/v1/disparity", files=files(*pair()), headers=headers).status_code == 200
        assert backend.runs == 2


def test_an_unexpected_failure_is_a_json_500_without_traceback() -> None:
    class Broken(GatedBackend):
        def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            raise RuntimeError("secret internal detail")

    with client({"broken": StereoMatcher.from_backend(Broken(), model="broken")}) as c:
        r = c.post("/v1/disparity", files=files(*pair()))
        error(r, 500, "internal_error", "log")
        assert "secret internal detail" not in r.text
        assert c.get("/healthz").status_code == 200          # and the server goes on


# --------------------------------------------------------------------------- load

def test_full_queue_is_503_with_retry_after_and_metrics_count_it() -> None:
    """workers=1, queue=1: one runs, one waits, the third is refused at once; all free afterwards."""
    backend = GatedBackend()
    gated = StereoMatcher.from_backend(backend, model="gated")
    with client({"gated": gated}, workers=1, queue=1) as c:
        results: list[int] = []
        post = lambda: results.append(c.post("/v1/disparity", files=files(*pair()), data={"output": "npy"})
                                      .status_code)
        threads = [threading.Thread(target=post) for _ in range(2)]
        threads[0].start()
        assert backend.started.acquire(timeout=10)           # the first is running
        threads[1].start()
        for _ in range(200):                                  # the second is admitted and waiting
            if c.get("/readyz").json()["waiting"] == 1:
                break
            threading.Event().wait(0.02)
        r = c.post("/v1/disparity", files=files(*pair()))
        error(r, 503, "queue_full", "retry after")
        assert int(r.headers["retry-after"]) >= 1
        metrics = c.get("/metrics").text
        assert "litematch_queue_depth 1.0" in metrics and "litematch_inference_running 1.0" in metrics
        backend.gate.set()
        for t in threads:
            t.join(10)
        assert results == [200, 200] and backend.runs == 2
        assert c.post("/v1/disparity", files=files(*pair())).status_code == 200
        metrics = c.get("/metrics").text
    assert 'litematch_requests_total{route="/v1/disparity",status="200"} 3.0' in metrics
    assert 'litematch_errors_total{status="503"} 1.0' in metrics
    assert "litematch_queue_depth 0.0" in metrics
    assert 'litematch_request_duration_seconds_count{route="/v1/disparity"} 4.0' in metrics
    assert 'litematch_inference_seconds_count{model="gated"} 3.0' in metrics


def test_timeout_is_504_and_the_slot_frees_when_the_run_ends() -> None:
    backend = GatedBackend()
    gated = StereoMatcher.from_backend(backend, model="gated")
    with client({"gated": gated}, workers=1, queue=0, timeout_s=0.3) as c:
        error(c.post("/v1/disparity", files=files(*pair())), 504, "timeout", "0.3 s", "--timeout")
        error(c.post("/v1/disparity", files=files(*pair())), 503, "queue_full")   # still running
        backend.gate.set()
        for _ in range(200):
            if c.get("/readyz").json()["running"] == 0:
                break
            threading.Event().wait(0.02)
        assert c.post("/v1/disparity", files=files(*pair())).status_code == 200


def test_models_load_once_and_random_weights_are_opt_in_and_reported(tiny_ckpt: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[str] = []
    real = StereoMatcher.__init__

    def counting(self: StereoMatcher, model: object, **kw: object) -> None:
        built.append(str(model))
        real(self, model, **kw)

    monkeypatch.setattr(StereoMatcher, "__init__", counting)
    with pytest.raises(ValueError, match="share the name tiny"):
        load_models([str(tiny_ckpt), str(tiny_ckpt)], backend="torch")
    matchers = load_models(["base"], backend="torch", random_init=True)
    assert built == ["base"]
    with client(matchers) as c:
        for _ in range(3):
            r = c.post("/v1/disparity", files=files(*pair()))
            assert r.status_code == 200 and r.headers["x-litematch-random-init"] == "true"
        assert c.get("/v1/models").json()["models"][0]["random_init"] is True
    assert built == ["base"]


# --------------------------------------------------------------------------- depth through a rig

def test_depth_equals_predict_with_the_rig(matcher: StereoMatcher, tmp_path: Path) -> None:
    from litematch_sdk.camera import StereoRig, write_opencv
    from litematch_sdk.serve import load_rigs

    k = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    d = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
    rig = StereoRig(k, d, k, d, cv2.Rodrigues(np.array([0.0, 0.01, 0.0]))[0], np.array([-0.12, 0.0, 0.0]),
                    size=(96, 64))
    write_opencv(tmp_path / "cam.yaml", rig)
    rigs = load_rigs([str(tmp_path / "cam.yaml")], unit="mm")
    assert list(rigs) == ["cam"] and rigs["cam"].unit == "mm"
    left, right = pair()
    want = matcher.predict(left, right, rig=rigs["cam"]).to_depth(max_depth=2000.0)
    assert np.isfinite(want).mean() > 0.5
    with client({"tiny": matcher}) as plain:
        error(plain.post("/v1/depth", files=files(left, right)), 422, "no_rig", "--rig")
    with client({"tiny": matcher}, rigs=rigs) as c:
        r = c.post("/v1/depth", files=files(left, right), data={"output": "npy", "max_depth": "2000"})
        assert r.status_code == 200 and r.headers["x-litematch-unit"] == "mm"
        np.testing.assert_allclose(np.load(io.BytesIO(r.content)), want, rtol=1e-6, equal_nan=True)
        body = c.post("/v1/depth", files=files(left, right), data={"output": "json", "colorbar": "true"}).json()
        assert body["range"]["unit"] == "mm" and body["depth_median"] > 0 and "depth_png" in body
        assert c.get("/v1/models").json()["rigs"][0]["name"] == "cam"
        error(c.post("/v1/depth", files=files(*pair(64, 128))), 422, "invalid_input", "128x64", "96x64")
        error(c.post("/v1/depth", files=files(left, right), data={"rig": "other"}), 422, "unknown_rig", "cam")


# --------------------------------------------------------------------------- hostile values

def test_a_model_named_outside_ascii_is_served() -> None:
    """The name goes into X-LiteMatch-Model, which HTTP carries in latin-1: every POST was a 500."""
    backend = GatedBackend()
    backend.gate.set()
    name = "modèle-深度\r\nX-Injected: 1"
    with client({name: StereoMatcher.from_backend(backend, model=name)}) as c:
        r = c.post("/v1/disparity", files=files(*pair()))
        assert r.status_code == 200, r.text
        assert r.headers["x-litematch-model"] == "mod%C3%A8le-%E6%B7%B1%E5%BA%A6%0D%0AX-Injected: 1"
        assert "x-injected" not in r.headers
        assert c.post("/v1/disparity", files=files(*pair()), data={"output": "json"}).json()["model"] == name


def test_absurd_values_are_422_and_never_echoed_whole() -> None:
    backend = GatedBackend()
    backend.gate.set()
    with client({"gated": StereoMatcher.from_backend(backend, model="gated")}) as c:
        error(c.post("/v1/disparity", files=files(*pair()), data={"scale": "1e308"}), 422, "invalid_input", "scale")
        huge = "x" * 900_000
        for field, code in (("cmap", "invalid_option"), ("model", "unknown_model")):
            r = c.post("/v1/disparity", files=files(*pair()), data={field: huge})
            error(r, 422, code)
            assert len(r.content) < 2000, (field, len(r.content))
    assert backend.runs == 0


def test_depth_range_upside_down_is_422(tmp_path: Path) -> None:
    from litematch_sdk.camera import StereoRig

    k = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    rig = StereoRig(k, np.zeros(5), k, np.zeros(5), np.eye(3), np.array([-0.12, 0.0, 0.0]), size=(96, 64),
                    rectified=True)
    backend = GatedBackend()
    backend.gate.set()
    with client({"gated": StereoMatcher.from_backend(backend, model="gated")}, rigs={"cam": rig}) as c:
        error(c.post("/v1/depth", files=files(*pair()), data={"min_depth": "5", "max_depth": "1"}), 422,
              "invalid_option", "min_depth 5 is not below max_depth 1")
    assert backend.runs == 0


@pytest.mark.parametrize("key", [" " + KEY, KEY + " ", KEY + "\t", "ключ-" + KEY, KEY + "\x7f"])
def test_keys_that_can_never_match_are_refused_at_start_up(key: str) -> None:
    """Headers arrive stripped and latin-1 decoded: such a key could never be presented."""
    from click.testing import CliRunner

    from litematch_sdk.cli import main

    with pytest.raises(ValueError, match="printable ASCII"):
        ServeSettings(api_key=key)
    r = CliRunner().invoke(main, ["serve", "--api-key", key])
    assert r.exit_code == 2 and "printable ASCII" in r.output, r.output
