"""What several test files share: the tiny LiteMatch config, the echo graph, image pairs, the
synthetic rig, the gated serve backend and the weights-manifest sandbox.

Tests import from here (`from helpers import TINY`), never from another test file.
"""
from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest
import torch
import torch.nn as nn
from PIL import Image

from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.model import build_model

#: A ~0.16M-parameter LiteMatch (16 disparity bins), so building, exporting and running it stays cheap.
TINY = dict(max_disp=64, stem_dims=(8, 16), feat_dim=16, e1_blocks=1, e1_heads=2, e2_stem_dims=(8, 16),
            cost_refine_steps=1, cost_refine_layers=2, cost_refine_hidden=16, corr_cost_dims=(8, 8),
            corr_disp_dims=(4, 4), corr_feat_dim=8, corr_dim=8,
            refine_dims=(16, 16, 16), refine_blocks=(1, 1, 1), refine_heads=(1, 1, 1),
            ir_hidden_dims=(16, 16, 16), ir_context_dims=(16, 16, 16), ir_context_blocks=(1, 1, 1),
            ir_motion_cost_dims=(8, 8), ir_motion_disp_dims=(4, 4), ir_motion_dim=16, ir_iters=2)
#: The weights hash the echo graph claims.
SHA = "ab" * 32


def tiny_model(variant: str = "base", seed: int = 0) -> nn.Module:
    """A random-init TINY LiteMatch in eval mode, the same for the same seed.

    It reads out by soft-argmax: a random volume has no peak, so its arg-max is decided by near-ties
    that any rounding flips (bf16 moved the tiny model's sub-bin disparities by 0.05-0.07 px against
    0.02 px with soft-argmax), while the expectation of a flat volume is smooth, which the precision
    and parity tests of these pipeline fixtures rely on. The sub-bin read-out is tested on its own
    (test_readout.py) and exported in test_export.py's IR graph and the shipped graphs."""
    torch.manual_seed(seed)
    return build_model(variant, config=LiteMatchConfig(variant=variant, readout="softargmax", **TINY)).eval()


def echo_graph(path: Path, *, size: tuple[int, int] | None = None, **meta: Any) -> Path:
    """A graph with LiteMatch I/O and metadata: disparity = left[:, 0], confidence = right[:, 1] / 255."""
    import onnx
    from onnx import TensorProto, helper

    from litematch_sdk.core.onnx_meta import build_metadata, write_metadata

    h, w = size or ("H", "W")
    io_ = lambda name, c: helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, c, h, w])
    ints = lambda name, v: helper.make_tensor(name, TensorProto.INT64, [1], [v])
    nodes = [helper.make_node("Slice", ["left", "zero", "one", "one"], ["disparity"]),
             helper.make_node("Slice", ["right", "one", "two", "one"], ["green"]),
             helper.make_node("Div", ["green", "c255"], ["confidence"])]
    graph = helper.make_graph(nodes, "echo", [io_("left", 3), io_("right", 3)],
                              [io_("disparity", 1), io_("confidence", 1)],
                              [ints("zero", 0), ints("one", 1), ints("two", 2),
                               helper.make_tensor("c255", TensorProto.FLOAT, [], [255.0])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    info = build_metadata(LiteMatchConfig(), weights_sha256=SHA, random_init=False, opset=18, precision="fp32",
                          height=size and size[0], width=size and size[1], batch=1)
    write_metadata(model, {**info, **meta})
    onnx.save(model, path)
    return path


def rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(1, 255, (h, w, 3), dtype=np.uint8)


def write_pair(left: Path, right: Path, h: int = 61, w: int = 93, seed: int = 0) -> None:
    """A random image and itself shifted 3 px left, written as the left and right views."""
    img = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    for path, im in ((left, img), (right, np.roll(img, -3, axis=1))):
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), im)


# --------------------------------------------------------------------------- the synthetic rig

W, H = 320, 240
K1 = np.array([[300.0, 0, 158.0], [0, 302.0, 121.0], [0, 0, 1]])
K2 = np.array([[296.0, 0, 163.0], [0, 298.0, 118.0], [0, 0, 1]])
D1 = np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])
D2 = np.array([-0.10, 0.02, -0.0008, 0.0006, 0.0])
R = cv2.Rodrigues(np.array([0.01, -0.03, 0.02]))[0]
T = np.array([-0.12, 0.004, -0.002])


# --------------------------------------------------------------------------- serve

def png(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def pair(h: int = 64, w: int = 96, shift: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random-texture pair whose right view is the left shifted by `shift` px."""
    rng = np.random.default_rng(seed)
    left = cv2.resize(rng.integers(0, 256, (h // 4, w // 4 + 4, 3), dtype=np.uint8), (w + 16, h),
                      interpolation=cv2.INTER_NEAREST)
    return left[:, :w].copy(), left[:, shift:w + shift].copy()


def files(left: np.ndarray | bytes, right: np.ndarray | bytes) -> dict[str, tuple[str, bytes, str]]:
    enc = lambda x: x if isinstance(x, bytes) else png(x)
    return {"left": ("l.png", enc(left), "image/png"), "right": ("r.png", enc(right), "image/png")}


class GatedBackend:
    """Returns disparity 1 everywhere, but only once `gate` is set; counts its runs."""

    pad_multiple, min_side, fixed_size = 32, 32, None

    def __init__(self) -> None:
        self.gate, self.started, self.runs = threading.Event(), threading.Semaphore(0), 0

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.runs += 1
        self.started.release()
        assert self.gate.wait(10), "test left the gate closed"
        shape = (1, 1, *left.shape[2:])
        return np.ones(shape, np.float32), np.full(shape, 0.5, np.float32)

    def describe(self) -> dict[str, object]:
        return {"backend": "gated", "device": "cpu", "variant": "base", "iters": None}


def wait_for(cond: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.02)


class Running:
    """A uvicorn server in a thread over a gated backend; `url` is http://127.0.0.1:PORT."""

    def __init__(self, backend: GatedBackend | None = None, **settings: object):
        import socket

        import uvicorn

        from litematch_sdk import StereoMatcher
        from litematch_sdk.serve import ServeSettings, create_app
        from litematch_sdk.serve.server import uvicorn_config

        self.backend = backend or GatedBackend()
        app = create_app({"gated": StereoMatcher.from_backend(self.backend, model="gated")},
                         ServeSettings(**settings))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn_config(app, ServeSettings(**settings), log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)
        self.thread.start()
        wait_for(lambda: self.server.started, "uvicorn to start")

    def stats(self) -> dict:
        import httpx

        return httpx.get(f"{self.url}/readyz", timeout=5).json()

    def stop(self) -> None:
        self.backend.gate.set()
        self.server.should_exit = True
        self.thread.join(15)
        self.sock.close()


# --------------------------------------------------------------------------- the weights sandbox

def weights_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> SimpleNamespace:
    """Point the shipped manifest and the home (cache + user manifest) at empty tmp dirs."""
    torch.set_num_threads(1)
    ns = SimpleNamespace(shipped=tmp_path / "shipped", home=tmp_path / "home", tmp=tmp_path)
    ns.shipped.mkdir()
    monkeypatch.setenv("LITEMATCH_MANIFEST_DIR", str(ns.shipped))
    monkeypatch.setenv("LITEMATCH_HOME", str(ns.home))
    monkeypatch.delenv("LITEMATCH_OFFLINE", raising=False)
    return ns


def save_base_ckpt(env: SimpleNamespace) -> Path:
    """The TINY base model saved in the sandbox, with trainer provenance."""
    from litematch_sdk.weights import save_checkpoint

    return save_checkpoint(env.tmp / "tiny-base.pt", tiny_model("base"), meta={"stage": 2, "steps": 10})


def weights_fixtures() -> tuple[Any, Any]:
    """The fixtures ``env`` (autouse: the sandbox above) and ``base_ckpt`` of a weights test module:
    ``env, base_ckpt = weights_fixtures()`` at its top."""
    @pytest.fixture(autouse=True)
    def env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> SimpleNamespace:
        return weights_env(tmp_path, monkeypatch)

    @pytest.fixture
    def base_ckpt(env: SimpleNamespace) -> Path:
        return save_base_ckpt(env)

    return env, base_ckpt


def released(src: Path, name: str, urls: tuple[str, ...] = (), aliases: tuple[str, ...] = ()) -> dict:
    """Register `src` in the shipped manifest as a release that is not downloaded yet."""
    from litematch_sdk.weights import add_entry, cache_path, find_entry, shipped_dir

    add_entry(src, name=name, variant="base", urls=urls, aliases=aliases, manifest_dir=shipped_dir())
    entry = find_entry(name)
    cache_path(entry).unlink()
    return entry
