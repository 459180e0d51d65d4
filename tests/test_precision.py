"""The accuracy contract of the reduced precisions: bf16/f16 against f32.

Contract: mean |delta d| <= 0.02 px and Bad-1 (against the ground truth) changes by <= 0.3 points,
on the bundled sample pair and the real Middlebury pair, here at small sizes with the tiny
random-init model (the figures of trained weights at full size are in the closing note). A
random model's disparity is almost flat, so its Bad-1 barely moves in any precision: the
Bad-1 half of the contract is weak here; the mean |delta d| half is not.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from litematch_sdk import StereoMatcher
from litematch_sdk.backends.openvino_backend import import_openvino, native_bf16
from litematch_sdk.core.precision import precision_note
from litematch_sdk.evaluation.metrics import error_counts
from litematch_sdk.io import load_image, read_disparity

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "data"
MEAN_TOL_PX = 0.02
BAD1_TOL_POINTS = 0.3
MAX_SIDE = 256


def bundled() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    gt, valid = read_disparity(EXAMPLES / "disp_gt.pfm")
    return load_image(EXAMPLES / "left.png"), load_image(EXAMPLES / "right.png"), gt, valid


def middlebury() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    data = pytest.importorskip("skimage.data")
    left, right, gt = data.stereo_motorcycle()
    valid = np.isfinite(gt) & (gt > 0)
    return left, right, np.where(valid, gt, 0).astype(np.float32), valid


def bad1(disp: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> float:
    return error_counts(disp, gt, valid).metrics()["bad1"]


def contract(reduced: StereoMatcher, full: StereoMatcher, pair: tuple[np.ndarray, ...]) -> tuple[float, float]:
    left, right, gt, valid = pair
    a = reduced.predict(left, right, max_side=MAX_SIDE).disparity
    b = full.predict(left, right, max_side=MAX_SIDE).disparity
    return float(np.abs(a - b).mean()), abs(bad1(a, gt, valid) - bad1(b, gt, valid))


@pytest.mark.parametrize("pair", [bundled, middlebury], ids=["bundled", "middlebury"])
def test_openvino_bf16_meets_the_contract(tiny_graph: Path, pair) -> None:
    core = import_openvino().Core()
    if not native_bf16(core):
        pytest.skip("OpenVINO reports no native bf16 (AMX-BF16 / AVX512-BF16) on this CPU: bf16 compiles f32 here")
    reduced = StereoMatcher(tiny_graph, backend="openvino", precision="bf16")
    full = StereoMatcher(tiny_graph, backend="openvino", precision="f32")
    assert (reduced.info["precision"], full.info["precision"]) == ("bf16", "f32")
    mean, bad = contract(reduced, full, pair())
    assert mean <= MEAN_TOL_PX and bad <= BAD1_TOL_POINTS
    assert mean > 0, "bf16 gave bit-identical disparities: the hint was not applied"


@pytest.mark.parametrize("precision", ["bf16", "f16"])
def test_torch_autocast_meets_the_contract_and_f32_stays_exact(tiny_ckpt: Path, precision: str) -> None:
    full = StereoMatcher(tiny_ckpt, backend="torch")
    exact = StereoMatcher(tiny_ckpt, backend="torch", precision="f32")
    reduced = StereoMatcher(tiny_ckpt, backend="torch", precision=precision)
    assert (full.info["precision"], reduced.info["precision"]) == ("f32", precision)
    assert reduced.info["precision_note"] == precision_note("torch", precision) and "precision_note" not in full.info
    left, right, gt, valid = bundled()
    np.testing.assert_array_equal(exact.predict(left, right, max_side=MAX_SIDE).disparity,
                                  full.predict(left, right, max_side=MAX_SIDE).disparity)
    mean, bad = contract(reduced, full, (left, right, gt, valid))
    assert 0 < mean <= MEAN_TOL_PX and bad <= BAD1_TOL_POINTS
