"""Memory estimated before allocating, bounded iterations, out-of-range
and non-finite outputs flagged, non-finite weights refused."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from helpers import tiny_model
from litematch_sdk import StereoMatcher
from litematch_sdk.cli import main
from litematch_sdk.core.config import MAX_IR_ITERS, LiteMatchConfig, variant_config
from litematch_sdk.runtime.memory import LIMIT_ENV, MemoryLimitError, network_mb
from litematch_sdk.runtime.screening import NonFiniteOutputError
from litematch_sdk.weights import WeightsError, load_model, save_checkpoint

pytestmark = pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED")


@pytest.fixture
def home(isolated_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """`isolated_home` (empty manifest and cache, one torch thread), working in tmp_path."""
    monkeypatch.chdir(tmp_path)
    return tmp_path

class ConstantBackend:
    """A backend whose disparity is `disparity(h, w)`; it counts its runs."""

    pad_multiple, min_side, fixed_size = 32, 32, None

    def __init__(self, disparity: Any = 2.0) -> None:
        self.disparity, self.runs = disparity, 0

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.runs += 1
        h, w = left.shape[2:]
        d = self.disparity(h, w) if callable(self.disparity) else np.full((h, w), self.disparity, np.float32)
        return d[None, None].astype(np.float32), np.full((1, 1, h, w), 0.5, np.float32)

    def describe(self) -> dict[str, Any]:
        return {"backend": "constant", "device": "cpu", "variant": "base"}


def matcher(backend: ConstantBackend) -> StereoMatcher:
    return StereoMatcher.from_backend(backend, model="constant")


def image(h: int, w: int) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)


# --------------------------------------------------------------------------- item 8: memory

def test_the_estimate_bounds_a_measured_bench_peak() -> None:
    """`litematch bench`'s peak (RSS over one run minus RSS after setup) at 128x256 lies under the
    estimate, and the estimate is not wildly above it."""
    from litematch_sdk.evaluation.latency import BenchConfig, run_bench

    row, = run_bench(BenchConfig(variant="base", backends=("torch",), sizes=((128, 256),), warmup=0, runs=1,
                                 threads=1))                  # memory, not latency: a loaded machine is fine
    measured = row["peak_mem_mb"] - row["setup_rss_mb"]
    assert 0 < measured <= network_mb((128, 256)) <= 3 * measured + 50, (measured, network_mb((128, 256)))


def test_a_size_that_does_not_fit_is_refused_with_the_max_side_that_does(monkeypatch: pytest.MonkeyPatch) -> None:
    backend = ConstantBackend()
    m = matcher(backend)
    monkeypatch.setenv(LIMIT_ENV, "300")
    big = image(1024, 1536)
    with pytest.raises(MemoryLimitError, match=r"1536x1024 pair .* needs about [\d,]+ MB .* only 300 MB is free; "
                                               r"the largest size that fits is a longest side of (\d+) px: pass "
                                               r"max_side=\1 \(CLI: --max-side \1\)") as err:
        m.predict(big, big)
    assert backend.runs == 0
    side = int(err.value.args[0].split("max_side=")[1].split(" ")[0])
    res = m.predict(big, big, max_side=side)                        # the suggested size does fit
    assert res.disparity.shape == (1024, 1536) and backend.runs == 1
    with pytest.raises(MemoryLimitError, match="a longest side of"):
        m.predict(big, big, max_side=side + 64)
    with pytest.raises(MemoryLimitError, match=r"or a scale of at most"):
        m.predict(image(64, 64), image(64, 64), scale=50)            # the issue's --scale 50


def test_a_huge_png_is_refused_from_its_header_before_decoding(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A PNG whose header says 16000x16000 (its pixel data is junk): the size check comes first."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", 16000, 16000, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))
    (tmp_path / "huge.png").write_bytes(png + b"junk")
    monkeypatch.setenv(LIMIT_ENV, "4000")
    with pytest.raises(MemoryLimitError, match="16000x16000 pair .* even decoding the images does not fit"):
        matcher(ConstantBackend()).predict(tmp_path / "huge.png", tmp_path / "huge.png")


def test_a_batch_skips_the_pair_that_does_not_fit_and_goes_on(home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name, (h, w) in (("big", (320, 448)), ("small", (64, 64))):
        for side in ("L", "R"):
            (home / side).mkdir(exist_ok=True)
            cv2.imwrite(str(home / side / f"{name}.png"), image(h, w))
    monkeypatch.setenv(LIMIT_ENV, "120")
    res = CliRunner().invoke(main, ["infer", "--left-dir", "L", "--right-dir", "R", "-o", "OUT", "--random-weights",
                                    "--backend", "torch"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "L/big.png / R/big.png: a 448x320 pair" in res.stderr and "--max-side" in res.stderr
    assert "wrote 1 of 2 results to OUT" in res.stdout and (home / "OUT" / "small.png").is_file()


# --------------------------------------------------------------------------- item 9: iterations

def test_iters_is_bounded_everywhere() -> None:
    assert variant_config("ir", MAX_IR_ITERS).ir_iters == MAX_IR_ITERS == 32
    for bad in (0, MAX_IR_ITERS + 1, 1000):
        with pytest.raises(ValueError, match=f"iters must be >= 1 and at most {MAX_IR_ITERS}, a whole number"):
            variant_config("ir", bad)
        with pytest.raises(WeightsError, match=f"at most {MAX_IR_ITERS}"):
            load_model("ir", iters=bad, random_init=True)
    with pytest.raises(ValueError, match="ir_iters must be at most 32"):
        LiteMatchConfig(variant="ir", ir_iters=1000)


def test_cli_iters_1000_is_refused() -> None:
    res = CliRunner().invoke(main, ["infer", "l.png", "r.png", "-o", "o.png", "--variant", "ir", "--iters", "1000"])
    assert res.exit_code == 2 and "1000 is not in the range 1<=x<=32" in res.output


def test_disparities_outside_the_image_are_flagged_invalid() -> None:
    def ramp(h: int, w: int) -> np.ndarray:                      # 0 .. 457 px across a 128-px-wide image
        return np.broadcast_to(np.linspace(0, 457, w, dtype=np.float32), (h, w)).copy()

    res = matcher(ConstantBackend(ramp)).predict(image(64, 128), image(64, 128))
    d = res.disparity
    np.testing.assert_array_equal(res.valid, (d > 0) & (d < 128))
    assert res.metadata["out_of_range_pixels"] == np.count_nonzero(d >= 128) > 0
    assert not res.valid[:, -1].any() and res.colorize()[:, -1].max() == 0          # drawn black


# --------------------------------------------------------------------------- item 14: non-finite

def test_nan_weights_are_refused_on_load(home: Path) -> None:
    model = tiny_model()
    name, param = next(iter(model.named_parameters()))
    with torch.no_grad():
        param.view(-1)[:3] = float("nan")
    ckpt = save_checkpoint(home / "nan.pt", model, half=False)
    with pytest.raises(WeightsError, match=rf"refusing to load .*nan\.pt: 1 non-finite \(NaN or inf\) keys: "
                                           rf"{name} \(3 of {param.numel()}\)"):
        load_model(ckpt)
    cv2.imwrite("l.png", image(64, 64))
    cv2.imwrite("r.png", image(64, 64))
    res = CliRunner().invoke(main, ["infer", "l.png", "r.png", "-o", "o.png", "--model", str(ckpt), "--backend",
                                    "torch"])
    assert res.exit_code == 1 and "non-finite (NaN or inf)" in res.stderr and not (home / "o.png").exists()


def test_non_finite_outputs_are_flagged_and_all_nan_is_an_error() -> None:
    def holes(h: int, w: int) -> np.ndarray:
        d = np.full((h, w), 3.0, np.float32)
        d[:4] = np.nan
        d[4, :2] = np.inf
        return d

    with pytest.warns(UserWarning, match=r"NaN or inf for \d+ of 4096 disparity"):
        res = matcher(ConstantBackend(holes)).predict(image(64, 64), image(64, 64))
    assert res.metadata["nonfinite_pixels"] == 4 * 64 + 2 and not res.valid[:4].any() and res.valid[5:].all()
    with pytest.raises(NonFiniteOutputError, match="NaN or inf for every one of the 4096 disparity pixels"):
        matcher(ConstantBackend(float("nan"))).predict(image(64, 64), image(64, 64))
