"""No error response of `litematch serve` shows a server path, the API key or a stack (once
a rig's size mismatch answered "the calibration /srv/.../stereo.yaml is for 444x300").

Every error the serve tests provoke is provoked here again, over a gated backend (no network runs),
a rig loaded from a calibration file under the test's tmp dir and backends whose errors carry paths;
each body and header is scanned for the tmp dir, the repository, $HOME, any absolute path under this
machine's top folders, the key, "Traceback" and 'File "'.
"""
from __future__ import annotations

import os
import re
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi", reason="needs the serve extra")
from fastapi.testclient import TestClient  # noqa: E402

from helpers import GatedBackend, files, pair, png  # noqa: E402
from litematch_sdk import StereoMatcher  # noqa: E402
from litematch_sdk.serve import ServeSettings, create_app  # noqa: E402
from litematch_sdk.serve.errors import scrub  # noqa: E402

pytestmark = pytest.mark.usefixtures("isolated_home")
KEY = "s3cret-" + "k" * 20
REPO = Path(__file__).resolve().parents[1]


def bomb(width: int, height: int) -> bytes:
    """A 1x1 PNG whose header claims `width` x `height`."""
    data = bytearray(png(np.zeros((1, 1), np.uint8)))
    data[16:24] = struct.pack(">II", width, height)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    return bytes(data)


class Failing(GatedBackend):
    """Raises `exc` from its network run (the gate open: nothing waits)."""

    def __init__(self, exc: BaseException):
        super().__init__()
        self.gate.set()
        self.exc = exc

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise self.exc


def served(backend: GatedBackend, name: str = "gated") -> dict[str, StereoMatcher]:
    return {name: StereoMatcher.from_backend(backend, model=name)}


def client(matchers: dict[str, StereoMatcher], rigs: dict | None = None, **settings: object) -> TestClient:
    return TestClient(create_app(matchers, ServeSettings(**settings), rigs), base_url="http://127.0.0.1",
                      raise_server_exceptions=False)


@pytest.fixture
def check(tmp_path: Path) -> Callable[..., None]:
    """check(response, status): the status is right and neither body nor headers leak anything."""
    secrets = {str(tmp_path), str(tmp_path.resolve()), str(REPO), KEY, "Traceback", 'File "'}
    home = os.path.expanduser("~")
    if len(home) > 1:
        secrets.add(home + "/")
    tops = "|".join(re.escape(t) for t in sorted(os.listdir("/")) if t not in ("", "v1", "static"))
    absolute = re.compile(rf"(?<![\w.])/(?:{tops})/")

    def checked(r, status: int) -> None:
        assert r.status_code == status, r.text
        if status >= 400:
            assert set(r.json()) == {"error"} and r.json()["error"]["message"], r.text
        text = r.text + "\n" + "\n".join(f"{k}: {v}" for k, v in r.headers.items())
        leaked = [s for s in secrets if s in text] + absolute.findall(text)
        assert not leaked, (leaked, text)
    return checked


def test_scrub_cuts_server_paths_to_their_names() -> None:
    cases = {"the calibration /srv/cal/stereo.yaml is for 444x300": "the calibration stereo.yaml is for 444x300",
             f"{REPO}/weights/a.pt: bad; /tmp/x/l.yaml + /tmp/y/r.yaml": "a.pt: bad; l.yaml + r.yaml",
             "'~/cal/kitti.txt' and C:\\cal\\left.yaml": "'kitti.txt' and left.yaml",
             "send PNG/JPEG (GET /v1/models), max_side 1/4, https://example.org/x/y":
                 "send PNG/JPEG (GET /v1/models), max_side 1/4, https://example.org/x/y"}
    if not os.path.isdir("/srv"):
        cases.pop(next(iter(cases)))
    for text, want in cases.items():
        assert scrub(text) == want, text


def test_no_error_response_shows_a_path_the_key_or_a_stack(tmp_path: Path, check: Callable[..., None]) -> None:
    from litematch_sdk.camera import StereoRig, write_opencv
    from litematch_sdk.serve import load_rigs

    left, right = pair()
    post = lambda c, route="/v1/disparity", **kw: c.post(route, **kw)  # noqa: E731
    ok = GatedBackend()
    ok.gate.set()
    with client(served(ok), max_image_pixels=200 * 200, max_pixels=64 * 96, max_request_pixels=2 * 200 * 200,
                max_body_bytes=40_000) as c:
        for kw, status in (
                ({"files": {"left": files(left, right)["left"]}}, 422),                     # a field missing
                ({"files": files(b"not an image", right)}, 422),
                ({"files": files(left, b"")}, 422),
                ({"files": files(png(left)[:200], right)}, 422),                          # truncated
                ({"files": files(left, right[:, :80])}, 422),                             # two sizes
                ({"files": files(*(np.zeros((16, 96, 3), np.uint8),) * 2)}, 422),        # too small
                ({"files": files(left, right), "data": {"max_side": "20"}}, 422),
                ({"files": files(left, right), "data": {"scale": "0.5", "max_side": "64"}}, 422),
                ({"files": files(left, right), "data": {"scale": "-1"}}, 422),
                ({"files": files(left, right), "data": {"scale": "1e308"}}, 422),
                ({"files": files(left, right), "data": {"scale": "2"}}, 422),             # over --max-pixels
                ({"files": files(left, right), "data": {"output": "gif"}}, 422),
                ({"files": files(left, right), "data": {"model": str(tmp_path / "nope.pt")}}, 422),
                ({"files": files(left, right), "data": {"iters": "8"}}, 422),
                ({"files": files(left, right), "data": {"iters": "0"}}, 422),
                ({"files": files(left, right), "data": {"cmap": "rainbowz"}}, 422),
                ({"files": files(left, right), "data": {"confidence": "true"}}, 422),
                ({"files": files(bomb(20000, 20000), bomb(20000, 20000))}, 422),          # per image
                ({"files": files(bomb(199, 199), bomb(199, 199))}, 422),                  # over --max-pixels
                ({"files": files(*(np.random.default_rng(0).integers(0, 256, (96, 128, 3), np.uint8),) * 2)},
                 413)):
            check(post(c, **kw), status)
        check(post(c, content=iter([b"x" * 10_000] * 5), headers={"content-type": "multipart/form-data; boundary=b"}),
              413)                                                                          # streamed, no length
        check(post(c, "/v1/depth", files=files(left, right)), 422)                         # no rig
        check(c.get("/v1/nothing"), 404)
        check(c.get("/static/../../etc/passwd"), 404)
        check(c.get("/v1/disparity"), 405)
        assert ok.runs == 0

    with client(served(ok), max_request_pixels=2 * 64 * 96 - 1) as c:
        check(post(c, files=files(left, right)), 422)                                      # --max-request-pixels
        check(post(c, files=files(left[:32], right[:32]), data={"model": "x" * 900_000}), 422)

    with client(served(ok), api_key=KEY) as c:                                              # 401: key missing, wrong
        for headers in ({}, {"Authorization": "Bearer " + KEY[:-1]}, {"X-API-Key": KEY.upper()}):
            check(post(c, files=files(left, right), headers=headers), 401)
        check(c.get("/v1/models"), 401)
        check(post(c, files=files(left, right), data={"cmap": "rainbowz"}, headers={"X-API-Key": KEY}), 422)

    # a rig loaded from a calibration file on this server (the reported leak), then the size it was not made for
    k = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    d = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
    calib = tmp_path / "calibrations" / "stereo.yaml"
    calib.parent.mkdir()
    write_opencv(calib, StereoRig(k, d, k, d, cv2.Rodrigues(np.array([0.0, 0.01, 0.0]))[0],
                                  np.array([-0.12, 0.0, 0.0]), size=(96, 64)))
    rigs = load_rigs([str(calib)])
    assert str(tmp_path) in rigs["stereo"].source            # the rig's own errors would name the file
    with client(served(ok), rigs=rigs) as c:
        r = post(c, "/v1/depth", files=files(*pair(64, 128)))
        check(r, 422)
        assert "'stereo'" in r.json()["error"]["message"] and "96x64" in r.json()["error"]["message"]
        check(post(c, "/v1/depth", files=files(left, right), data={"rig": "other"}), 422)
        check(post(c, "/v1/depth", files=files(left, right), data={"min_depth": "5", "max_depth": "1"}), 422)
        check(c.get("/v1/models"), 200)                       # a rig's "source" is its file's name only
        assert c.get("/v1/models").json()["rigs"][0]["source"] == "stereo.yaml"
        assert ok.runs == 0

    # SDK errors raised while predicting whose messages carry server paths: 422, 503 and 500
    where = f"{tmp_path}/graphs/model.onnx"
    from litematch_sdk.backends import BackendError
    from litematch_sdk.camera import CalibrationError
    from litematch_sdk.runtime.memory import MemoryLimitError

    for exc, status, named in ((BackendError(f"{where}: the graph failed"), 422, "model.onnx: the graph failed"),
                               (CalibrationError(f"{calib}: bad"), 422, "stereo.yaml: bad"),
                               (MemoryLimitError(f"{where}: does not fit"), 422, "model.onnx: does not fit"),
                               (ValueError(f"cannot read {REPO}/x.png"), 422, "cannot read x.png"),
                               (MemoryError(), 503, "smaller max_side"),
                               (RuntimeError(f"{where}\nTraceback (most recent call last):"), 500, "log")):
        with client(served(Failing(exc), name=str(tmp_path / "m.pt"))) as c:
            r = post(c, files=files(left, right))
            check(r, status)
            assert named in r.json()["error"]["message"], r.text

    # 504 (no result within --timeout), then 503 (the one slot still busy)
    slow = GatedBackend()
    with client(served(slow), workers=1, queue=0, timeout_s=0.3) as c:
        check(post(c, files=files(left, right)), 504)
        check(post(c, files=files(left, right)), 503)
        slow.gate.set()

