"""StereoMatcher and StereoResult on the torch backend (random weights) and on fake backends."""
from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from litematch_sdk import StereoMatcher, StereoResult
from litematch_sdk.backends import Backend, BackendError
from litematch_sdk.core import config
from litematch_sdk.io import ImageError, read_disparity, save_image
from litematch_sdk.runtime.matcher import UNTRAINED_WARNING
from litematch_sdk.weights import WeightsError, save_checkpoint, sha256_file

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]


@pytest.fixture(scope="module")
def random_base() -> StereoMatcher:
    torch.manual_seed(0)
    return StereoMatcher("base", backend="torch", random_init=True)


class FakeBackend:
    """Disparity = `value` everywhere, or (value None) the left image's red channel; confidence = green / 255."""

    pad_multiple = config.PAD_MULTIPLE
    min_side = config.MIN_SIDE
    fixed_size = None

    def __init__(self, value: float | None = None):
        self.value = value
        self.shapes: list[tuple[int, ...]] = []

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.shapes.append(left.shape)
        disp = left[:, :1].copy() if self.value is None else np.full_like(left[:, :1], self.value)
        return disp, left[:, 1:2] / 255

    def describe(self) -> dict[str, Any]:
        return {"backend": "fake", "device": "cpu"}


def fake(value: float | None = None) -> StereoMatcher:
    return StereoMatcher.from_backend(FakeBackend(value), model="fake")


def rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(1, 255, (h, w, 3), dtype=np.uint8)


# --------------------------------------------------------------------------- torch, random weights

@pytest.mark.parametrize("size", [(64, 96), (61, 93)])
def test_random_torch_prediction_shapes_and_metadata(random_base: StereoMatcher, size: tuple[int, int]) -> None:
    left = rgb(*size)
    res = random_base.predict(left, np.roll(left, -2, axis=1))
    assert res.disparity.shape == res.confidence.shape == res.valid.shape == size
    assert res.disparity.dtype == res.confidence.dtype == np.float32 and res.valid.dtype == bool
    assert 0.0 <= res.confidence.min() and res.confidence.max() <= 1.0
    d = res.disparity                  # random weights: some disparities reach past the image width
    np.testing.assert_array_equal(res.valid, np.isfinite(d) & (d > 0) & (d < size[1]))
    m = res.metadata
    assert m["out_of_range_pixels"] == np.count_nonzero(d >= size[1])
    assert (m["backend"], m["device"], m["variant"], m["iters"], m["random_init"]) == ("torch", "cpu", "base",
                                                                                       None, True)
    assert m["input_size"] == size and m["padded_size"] == (64, 96) and m["scale"] == 1.0
    assert set(m["latency_ms"]) == {"preprocess", "model", "postprocess", "total"}
    assert min(m["latency_ms"].values()) >= 0


def test_padding_and_crop_match_running_the_network_by_hand(random_base: StereoMatcher) -> None:
    left, right = rgb(61, 93, 1), rgb(61, 93, 2)
    res = random_base.predict(left, right)
    pad = lambda a: torch.from_numpy(np.pad(a.astype(np.float32), ((0, 3), (0, 3), (0, 0)), mode="edge")
                                     .transpose(2, 0, 1)[None].copy())
    with torch.inference_mode():
        disp, conf = random_base.backend.model.infer(pad(left), pad(right))
    np.testing.assert_array_equal(res.disparity, disp[0, 0, :61, :93].numpy())
    np.testing.assert_array_equal(res.confidence, conf[0, 0, :61, :93].numpy())


def test_untrained_warning_is_loud_and_once_per_matcher() -> None:
    m = StereoMatcher("base", backend="torch", random_init=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m.predict(rgb(64, 96), rgb(64, 96))
        m.predict(rgb(64, 96), rgb(64, 96))
    msgs = [str(w.message) for w in caught]
    assert msgs == [UNTRAINED_WARNING] and "UNTRAINED random weights" in msgs[0]


def test_trained_checkpoint_has_no_warning_and_records_its_sha(tmp_path: Path) -> None:
    from litematch_sdk.model import build_model

    path = save_checkpoint(tmp_path / "net.pt", build_model("base"))
    m = StereoMatcher(path, backend="torch")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = m.predict(rgb(64, 96), rgb(64, 96))
    assert res.metadata["weights_sha256"] == sha256_file(path) and res.metadata["random_init"] is False
    assert res.metadata["weights_path"] == str(path)


def test_ir_iters_and_variant_checks() -> None:
    m = StereoMatcher("ir", backend="torch", iters=2, random_init=True)
    assert (m.info["variant"], m.info["iters"]) == ("ir", 2)
    with pytest.raises(WeightsError, match="only to the 'ir' variant"):
        StereoMatcher("base", backend="torch", iters=2, random_init=True)
    with pytest.raises(WeightsError, match="variant='ir' was requested"):
        StereoMatcher("base", backend="torch", variant="ir", random_init=True)


# --------------------------------------------------------------------------- geometry with a fake backend

def test_fake_backend_satisfies_the_protocol() -> None:
    assert isinstance(FakeBackend(), Backend)


def test_odd_size_round_trips_exactly_through_predict() -> None:
    left = rgb(61, 93)
    backend = FakeBackend()
    res = StereoMatcher.from_backend(backend).predict(left, left)
    assert backend.shapes == [(1, 3, 64, 96)]
    np.testing.assert_array_equal(res.disparity, left[:, :, 0].astype(np.float32))
    np.testing.assert_allclose(res.confidence, left[:, :, 1] / 255, rtol=1e-6)


@pytest.mark.parametrize("kw, net", [({"scale": 0.5}, (32, 48)), ({"max_side": 48}, (32, 48)),
                                     ({"scale": 2.0}, (128, 192))])
def test_disparity_values_are_in_input_pixels_after_resizing(kw: dict, net: tuple[int, int]) -> None:
    res = fake(10.0).predict(rgb(64, 96), rgb(64, 96), **kw)
    assert res.disparity.shape == (64, 96) and res.metadata["network_size"] == net
    np.testing.assert_allclose(res.disparity, 10.0 * 96 / net[1], rtol=1e-6)


def test_input_kinds_are_converted_to_rgb_0_255(tmp_path: Path) -> None:
    img = rgb(64, 96)
    grey = img[:, :, 0]
    m = fake()
    red = lambda src, **kw: m.predict(src, src, **kw).disparity
    np.testing.assert_array_equal(red(grey), grey)
    np.testing.assert_array_equal(red(np.dstack([img, np.full_like(grey, 7)])), img[:, :, 0])
    np.testing.assert_allclose(red(img.astype(np.uint16) * 257), img[:, :, 0], rtol=1e-5)
    np.testing.assert_allclose(red(img.astype(np.float32) / 255), img[:, :, 0], rtol=1e-5)
    np.testing.assert_array_equal(red(Image.fromarray(img)), img[:, :, 0])
    np.testing.assert_array_equal(red(save_image(tmp_path / "l.png", img)), img[:, :, 0])
    np.testing.assert_array_equal(red(str(tmp_path / "l.png")), img[:, :, 0])
    np.testing.assert_array_equal(red(img[:, :, ::-1].copy(), bgr=True), img[:, :, 0])
    np.testing.assert_array_equal(red(img, bgr=True), img[:, :, 2])


@pytest.mark.parametrize("left, right, msg", [
    (rgb(64, 96), rgb(64, 97), r"left image is 96x64 \(WxH\) but right image is 97x64"),
    (rgb(31, 96), rgb(31, 96), r"96x31 \(WxH\) but each side must be at least 32 px"),
    ("missing_left.png", "missing_right.png", "file not found: missing_left.png"),
    (np.zeros((64, 96, 2), np.uint8), np.zeros((64, 96, 2), np.uint8), "unsupported channel count 2"),
])
def test_bad_inputs_name_the_problem(left: Any, right: Any, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        fake().predict(left, right)


def test_corrupt_file_is_an_image_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG not really")
    with pytest.raises(ImageError, match="corrupt"):
        fake().predict(bad, bad)


def test_scale_too_small_for_the_network() -> None:
    with pytest.raises(ValueError, match="below the minimum side of 32 px"):
        fake().predict(rgb(61, 93), rgb(61, 93), scale=0.5)


def test_predict_batch_is_lazy_and_draws_progress_on_stderr(capsys: pytest.CaptureFixture) -> None:
    pairs = [(rgb(64, 96, i), rgb(64, 96, i)) for i in range(3)]
    out = fake().predict_batch(pairs, progress=True, scale=0.5)
    assert not isinstance(out, list)
    results = list(out)
    assert [r.metadata["network_size"] for r in results] == [(32, 48)] * 3
    for (left, _), res in zip(pairs, results):
        np.testing.assert_array_equal(res.disparity.shape, (64, 96))
    assert "stereo" in capsys.readouterr().err
    list(fake().predict_batch(pairs[:1]))
    assert capsys.readouterr().err == ""


# --------------------------------------------------------------------------- construction errors

def test_missing_checkpoint_is_never_silently_random() -> None:
    with pytest.raises(WeightsError, match="unknown checkpoint 'base'"):
        StereoMatcher("base", backend="torch")
    with pytest.raises(WeightsError, match="unknown checkpoint 'nope'"):
        StereoMatcher("nope", backend="torch", random_init=True)
    with pytest.raises(WeightsError, match="checkpoint file not found"):
        StereoMatcher("missing.pt", backend="torch")


@pytest.mark.parametrize("kw, msg", [
    ({"model": "net.onnx", "backend": "torch"}, "only onnxruntime runs"),
    ({"model": "net.onnx", "random_init": True}, "carries its own weights"),
    ({"backend": "tensorflow", "random_init": True}, "unknown backend 'tensorflow'"),
    ({"backend": "torch", "device": "tpu", "random_init": True}, "use 'cpu' or 'cuda'"),
])
def test_bad_configuration_is_explained(kw: dict, msg: str) -> None:
    with pytest.raises(BackendError, match=msg):
        StereoMatcher(**kw)


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_a_gpu_is_a_clear_error() -> None:
    with pytest.raises(BackendError, match="torch sees no CUDA GPU.*use device='cpu'"):
        StereoMatcher("base", backend="torch", device="cuda", random_init=True)


def test_missing_onnxruntime_names_the_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(BackendError, match="pip install onnxruntime"):
        StereoMatcher("base", backend="onnxruntime", random_init=True)


# --------------------------------------------------------------------------- StereoResult

def result(disp: list[list[float]]) -> StereoResult:
    d = np.asarray(disp, np.float32)
    return StereoResult(disparity=d, confidence=np.full_like(d, 0.5), valid=np.isfinite(d) & (d > 0))


def test_to_depth_against_hand_computed_values() -> None:
    depth = result([[10.0, 20.0], [0.0, -2.0]]).to_depth(fx=700.0, baseline=0.5)
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth[0], [35.0, 17.5])
    assert np.isnan(depth[1]).all()


@pytest.mark.parametrize("fx, baseline", [(0.0, 0.5), (700.0, -0.1), (float("nan"), 0.5)])
def test_to_depth_refuses_non_positive_calibration(fx: float, baseline: float) -> None:
    with pytest.raises(ValueError, match="must be a positive number"):
        result([[10.0]]).to_depth(fx, baseline)


def test_colorize_is_uint8_rgb_with_black_invalid_pixels() -> None:
    img = result([[10.0, 20.0], [0.0, 15.0]]).colorize("turbo")
    assert img.shape == (2, 2, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[1, 0], [0, 0, 0])
    assert img[0, 0].any() and not np.array_equal(img[0, 0], img[0, 1])


def test_save_by_extension_and_kind(tmp_path: Path) -> None:
    r = result([[10.0, 20.5], [0.0, 15.25]])
    color = cv2.imread(str(r.save(tmp_path / "c.png")), cv2.IMREAD_UNCHANGED)
    assert color.shape == (2, 2, 3) and color.dtype == np.uint8
    for name in ("d.pfm", "d.npy"):
        d, ok = read_disparity(r.save(tmp_path / name))
        np.testing.assert_array_equal(ok, r.valid)
        np.testing.assert_array_equal(d[ok], r.disparity[ok])
    d, ok = read_disparity(r.save(tmp_path / "kitti.png", kind="raw"))
    np.testing.assert_array_equal(d[ok], r.disparity[ok])
    conf = cv2.imread(str(r.save(tmp_path / "conf.png", kind="confidence")), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(conf, np.full((2, 2), 128, np.uint8))


@pytest.mark.parametrize("name, kind, msg", [("x.png", "depth", "unknown save kind"),
                                             ("x.gif", None, "unknown image extension"),
                                             ("x.tif", "raw", "unknown disparity file extension")])
def test_save_errors_write_nothing(tmp_path: Path, name: str, kind: str | None, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        result([[10.0]]).save(tmp_path / name, kind=kind)
    assert list(tmp_path.iterdir()) == []


def test_prepost_benchmark_runs_at_a_small_size(capsys: pytest.CaptureFixture) -> None:
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "prepost_overhead.py"
    spec = importlib.util.spec_from_file_location("prepost_overhead", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    # The verdict depends on timing, so the test pins it with targets no timing can miss.
    small = ["--height", "64", "--width", "96", "--repeats", "1", "--threads", "1"]
    assert bench.main([*small, "--target", "1e9"]) == 0
    out = capsys.readouterr().out
    assert "base at 64x96 (HxW)" in out and "(pre + post) / model = " in out and ": ok" in out
    assert bench.main([*small, "--target", "0"]) == 1
    assert "ABOVE TARGET" in capsys.readouterr().out
