"""One matcher shared by many threads from its very first call, on every installed backend.

OpenVINO's Python binding initialises pybind11's numpy API once per process, inside a C++ static
guard, and that initialisation takes the GIL: two threads' first ``infer`` calls could deadlock
(one holds the GIL waiting for the guard, the other the guard waiting for the GIL), about one
fresh process in two with 16 threads. The hang is in a fresh process only, so each try runs a
new interpreter under a timeout; a hung one is killed and counted.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import echo_graph

ROOT = Path(__file__).resolve().parents[1]
#: Fresh processes per backend, threads in each; before the fix 6 OpenVINO tries all finishing
#: had a chance of about 1/64.
TRIES = {"openvino": 6, "onnxruntime": 2, "torch": 1}
THREADS = 16
TRY_TIMEOUT_S = 30

FIRST_CALLS = r"""
import sys, threading
import numpy as np
from litematch_sdk import StereoMatcher

backend, graph, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
if backend == "torch":
    from litematch_sdk.core.config import LiteMatchConfig
    from litematch_sdk.model import build_model
    sys.path.insert(0, sys.argv[4])
    from helpers import TINY
    from litematch_sdk.backends.torch_backend import TorchBackend
    m = StereoMatcher.from_backend(TorchBackend(build_model("base", config=LiteMatchConfig(variant="base", **TINY)),
                                                threads=1), model="tiny")
else:
    m = StereoMatcher(graph, backend=backend, precision="f32", threads=1)
left = np.random.default_rng(0).integers(1, 255, (40, 60, 3), dtype=np.uint8)
barrier, done = threading.Barrier(n), []

def first_predict():
    barrier.wait()
    done.append(m.predict(left, left).disparity.shape)

threads = [threading.Thread(target=first_predict) for _ in range(n)]
for t in threads:
    t.start()
for t in threads:
    t.join()
assert done == [(40, 60)] * n, done
print("all answered")
"""


@pytest.mark.parametrize("backend", list(TRIES))
def test_first_predicts_of_many_threads_on_a_fresh_matcher_all_finish(backend: str, tmp_path: Path) -> None:
    pytest.importorskip({"onnxruntime": "onnxruntime", "openvino": "openvino", "torch": "torch"}[backend])
    graph = echo_graph(tmp_path / "echo.onnx")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1", "LITEMATCH_HOME": str(tmp_path / "home")}
    hung = 0
    for _ in range(TRIES[backend]):
        try:
            out = subprocess.run([sys.executable, "-c", FIRST_CALLS, backend, str(graph), str(THREADS),
                                  str(Path(__file__).parent)], env=env, capture_output=True, text=True,
                                 timeout=TRY_TIMEOUT_S)
        except subprocess.TimeoutExpired:         # subprocess.run kills the child before raising
            hung += 1
            continue
        assert out.returncode == 0 and "all answered" in out.stdout, out.stderr[-2000:]
    assert hung == 0, f"{hung} of {TRIES[backend]} fresh processes hung on {THREADS} threads' first predict"


def test_serve_loads_each_model_with_one_inference_done(tiny_ckpt: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`litematch serve` builds its app (and so answers /readyz) only after load_models returns: each
    model has then finished one inference on the loading thread."""
    pytest.importorskip("fastapi", reason="needs the serve extra")
    from litematch_sdk.backends.torch_backend import TorchBackend
    from litematch_sdk.serve import load_models

    sizes: list[tuple[int, ...]] = []
    real = TorchBackend.run
    monkeypatch.setattr(TorchBackend, "run", lambda self, l, r: (sizes.append(l.shape), real(self, l, r))[1])
    matchers = load_models([str(tiny_ckpt)], backend="torch", threads=1)
    assert list(matchers) == ["tiny"] and sizes == [(1, 3, 32, 32)]


# --------------------------------------------------------------------------- nothing blocks the event loop

def test_openvino_describe_reads_nothing_from_the_compiled_model(tmp_path: Path) -> None:
    """OpenVINO's get_property waits for a running inference to end (0.8 s of a 1.3 s run here), so
    the facts a prediction's metadata and the server need are read once, at open."""
    pytest.importorskip("openvino")
    from litematch_sdk.backends.openvino_backend import OpenVinoBackend

    b = OpenVinoBackend(echo_graph(tmp_path / "echo.onnx"), precision="f32", threads=1, cache_dir=None)

    class Busy:                       # a compiled model whose every property read would wait
        def __getattr__(self, name: str) -> object:
            raise AssertionError(f"describe() called compiled.{name}")

    b.compiled = Busy()
    assert b.describe()["threads"] == 1


def test_a_running_inference_never_stalls_the_event_loop(tmp_path: Path) -> None:
    """A backend whose describe() blocks while it runs (as OpenVINO's did): with the one worker busy,
    /healthz and the 503 for a second POST still answer at once."""
    pytest.importorskip("fastapi", reason="needs the serve extra")
    import threading
    import time

    import httpx

    from helpers import GatedBackend, Running, files, pair

    class DescribeWaits(GatedBackend):
        def describe(self) -> dict[str, object]:
            if self.runs:                          # after start-up: waits for the running inference
                assert self.gate.wait(10)
            return super().describe()

    srv = Running(backend=DescribeWaits(), workers=1, queue=0)
    try:
        first = threading.Thread(target=lambda: httpx.post(f"{srv.url}/v1/disparity", files=files(*pair()),
                                                           timeout=20))
        first.start()
        assert srv.backend.started.acquire(timeout=10)
        t0 = time.monotonic()
        assert httpx.get(f"{srv.url}/healthz", timeout=5).status_code == 200
        busy = httpx.post(f"{srv.url}/v1/disparity", files=files(*pair()), timeout=5)
        waited = time.monotonic() - t0
        assert busy.status_code == 503 and waited < 1.0, (busy.status_code, waited)
        srv.backend.gate.set()
        first.join(10)
    finally:
        srv.stop()
