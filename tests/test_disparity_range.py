"""The disparity-range warning: measured share of valid pixels in the network's top bins."""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from litematch_sdk import StereoMatcher
from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.io import read_disparity
from litematch_sdk.runtime.disparity_range import (
    TOP_BINS,
    WARN_SHARE,
    DisparityRangeWarning,
    check_range,
    disparity_limit,
)

SAMPLE_GT = Path(__file__).resolve().parents[1] / "examples" / "data" / "disp_gt.pfm"
CFG = LiteMatchConfig()
LIMIT = {"max_disp": CFG.max_disp, "disp_bins": CFG.disp_bins}


def test_share_and_threshold_against_hand_counts() -> None:
    assert (CFG.max_disp, CFG.disp_bins) == (192, 48)       # what the numbers below assume
    d = np.full((10, 10), 50.0, np.float32)
    d[0, :3] = [176.0, 180.0, 250.0]                       # three at or above 192 - 4 bins * 4 px = 176
    d[0, 3] = 175.9
    valid = np.ones(d.shape, bool)
    valid[9] = False                                         # 90 valid pixels
    check = check_range(d, valid, **LIMIT)
    assert check.threshold_px == 176.0 and check.limit_px == 192.0
    assert check.top_bin_share == pytest.approx(3 / 90)
    assert "3.3% of the valid pixels have disparity >= 176 px" in check.warning()
    assert "--scale 0.5" in check.warning() and "--max-disparity N" in check.warning()
    half = check_range(d * 2, valid, **LIMIT, scale=0.5)    # the same scene predicted at half size
    assert half.threshold_px == 352.0 and half.top_bin_share == pytest.approx(3 / 90)
    assert check_range(d, np.zeros_like(valid), **LIMIT).top_bin_share == 0.0


def test_fires_on_synthetic_pairs_up_to_300px_and_not_on_the_bundled_sample() -> None:
    fired, beyond = [], []
    for seed in range(8):
        s = render_pair(seed, 96, 384, max_disp=300.0, photometric=False)
        valid = s.disp > 0
        check = check_range(s.disp, valid, **LIMIT)
        out_of_range = float(np.mean(s.disp[valid] > CFG.max_disp))
        beyond.append(out_of_range)
        fired.append(check.warning() is not None)
        if out_of_range >= 0.05:                           # 5 % of the scene beyond 192 px: must fire
            assert fired[-1], (seed, out_of_range, check)
        if s.disp[valid].max() < CFG.max_disp - TOP_BINS * 4:
            assert not fired[-1], (seed, check)
        assert check.limit_px == 192.0
        # The fix the warning names: at half size the same pair is inside the range.
        assert check_range(s.disp, valid, **LIMIT, scale=0.5).top_bin_share < WARN_SHARE or out_of_range > 0.3
    assert sum(fired) >= 2 and max(beyond) >= 0.05           # the seeds include scenes beyond the range
    disp, valid = read_disparity(SAMPLE_GT)
    sample = check_range(disp, valid, **LIMIT)
    assert sample.top_bin_share == 0.0 and sample.warning() is None


class ConstantBackend:
    """A backend whose network-resolution disparity is one value everywhere."""

    pad_multiple, min_side, fixed_size = 32, 32, None

    def __init__(self, value: float, meta: dict[str, Any] | None = None):
        self.value = value
        if meta is not None:
            self.meta = meta

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = (1, 1, *left.shape[2:])
        return np.full(shape, self.value, np.float32), np.full(shape, 0.5, np.float32)

    def describe(self) -> dict[str, Any]:
        return {"backend": "constant", "device": "cpu"}


def test_matcher_warns_once_and_records_the_share() -> None:
    img = np.zeros((64, 512, 3), np.uint8)
    matcher = StereoMatcher.from_backend(ConstantBackend(185.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = matcher.predict(img, img)
        second = matcher.predict(img, img)
    ours = [w for w in caught if issubclass(w.category, DisparityRangeWarning)]
    assert len(ours) == 1 and "100.0% of the valid pixels" in str(ours[0].message)
    for r in (first, second):
        assert r.metadata["disparity_range"] == {"top_bin_share": 1.0, "threshold_px": 176.0, "limit_px": 192.0,
                                                 "scale": 1.0}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DisparityRangeWarning)  # 100 network px at half size: 200 input px
        half = StereoMatcher.from_backend(ConstantBackend(100.0)).predict(img, img, scale=0.5)
    assert half.metadata["disparity_range"]["top_bin_share"] == 0.0
    assert half.metadata["disparity_range"]["threshold_px"] == 352.0


def test_the_limit_comes_from_the_graph_or_the_model_config() -> None:
    assert disparity_limit(ConstantBackend(1.0, meta={"max_disp": 256, "disp_bins": 64})) == (256, 64)
    assert disparity_limit(ConstantBackend(1.0)) == (CFG.max_disp, CFG.disp_bins)

    class Torchish(ConstantBackend):
        model = type("Net", (), {"cfg": LiteMatchConfig(max_disp=128)})()

    assert disparity_limit(Torchish(1.0)) == (128, 32)


# --------------------------------------------------------------------------- max_disparity

SHIPPED_GRAPH = Path(__file__).resolve().parents[1] / "weights_manifest" / "files" / "litematch-base-synth-v5.onnx"
SHIFT = 250


def _shifted_pair(h: int = 128, w: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random texture (8 px cells) and its copy shifted SHIFT px (x_right = x_left - SHIFT): past
    the 192 px range."""
    import cv2

    rng = np.random.default_rng(4)
    big = cv2.resize(rng.integers(0, 256, (h // 8, (w + SHIFT) // 8 + 1, 3), dtype=np.uint8), (w + SHIFT + 8, h),
                     interpolation=cv2.INTER_LINEAR)
    return big[:, :w].copy(), big[:, SHIFT:SHIFT + w].copy()


def test_fitting_scale() -> None:
    from litematch_sdk.runtime.disparity_range import fitting_scale

    assert fitting_scale(100, **LIMIT) == 1.0 and fitting_scale(352, **LIMIT) == 0.5
    with pytest.raises(ValueError, match="positive number of pixels"):
        fitting_scale(0, **LIMIT)


@pytest.mark.skipif(not SHIPPED_GRAPH.is_file(), reason="the shipped base graph is not in this checkout")
def test_max_disparity_recovers_a_shift_past_the_range_that_full_scale_saturates() -> None:
    pytest.importorskip("onnxruntime")
    left, right = _shifted_pair()
    m = StereoMatcher(SHIPPED_GRAPH, backend="onnxruntime", threads=1)
    seen = slice(SHIFT + 16, None)                                   # left columns the right view also shows
    full = m.predict(left, right)
    assert full.metadata["max_disparity"] is None and full.metadata["scale"] == 1.0
    # Measured: the shipped base model does not pile up in the top bins here, it aliases to a wrong
    # match (median 58 px, 5-95 % 22..129 px), so only max_disparity helps, not the top-bin warning.
    assert np.median(full.disparity[:, seen]) < 150
    with warnings.catch_warnings():
        warnings.simplefilter("error", DisparityRangeWarning)
        fit = m.predict(left, right, max_disparity=280)
    assert fit.metadata["max_disparity"] == {"asked_px": 280.0, "scale": pytest.approx(176 / 280, abs=0.01)}
    assert fit.disparity.shape == left.shape[:2]
    assert abs(np.median(fit.disparity[:, seen]) - SHIFT) < 5             # measured 248.6 px
    with pytest.raises(ValueError, match="either scale or max_disparity"):
        m.predict(left, right, scale=0.5, max_disparity=280)


# --------------------------------------------------------------------------- swapped views

@pytest.mark.skipif(not SHIPPED_GRAPH.is_file(), reason="the shipped base graph is not in this checkout")
def test_swapped_views_warn_with_the_fix_and_swap_corrects(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    from click.testing import CliRunner

    from litematch_sdk.cli import main
    from litematch_sdk.runtime.views import SwappedViewsWarning

    data = SAMPLE_GT.parent
    m = StereoMatcher(SHIPPED_GRAPH, backend="onnxruntime", threads=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SwappedViewsWarning)
        good = m.predict(data / "left.png", data / "right.png", max_side=256)
    assert "swap_check" not in good.metadata and good.metadata["swapped_views"] is False
    with pytest.warns(SwappedViewsWarning, match="look swapped.*--swap"):
        bad = m.predict(data / "right.png", data / "left.png", max_side=256)
    check = bad.metadata["swap_check"]                         # measured 0.42 as given, 0.82 swapped
    assert check["swapped"] and check["swapped_confidence"] > check["confidence"] + 0.3
    fixed = m.predict(data / "right.png", data / "left.png", max_side=256, swap=True)
    np.testing.assert_array_equal(fixed.disparity, good.disparity)
    assert fixed.metadata["swapped_views"] is True
    args = ["infer", str(data / "right.png"), str(data / "left.png"), "--model", str(SHIPPED_GRAPH), "--backend",
            "onnxruntime", "--max-side", "256", "--threads", "1"]
    res = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "bad.png")])
    assert res.exit_code == 0 and "look swapped" in res.output and "--swap" in res.output
    res = CliRunner().invoke(main, [*args, "--swap", "-o", str(tmp_path / "ok.png")])
    assert res.exit_code == 0 and "look swapped" not in res.output, res.output
