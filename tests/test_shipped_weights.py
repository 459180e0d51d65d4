"""The shipped starter checkpoints: found by alias, checksummed, and far better than a guess."""
from pathlib import Path

import numpy as np
import pytest

from litematch_sdk import StereoMatcher
from litematch_sdk.io import load_image, read_pfm

DATA = Path(__file__).resolve().parents[1] / "examples" / "data"


@pytest.fixture(scope="module")
def sample() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return load_image(DATA / "left.png"), load_image(DATA / "right.png"), read_pfm(DATA / "disp_gt.pfm")


@pytest.mark.parametrize("alias, max_epe", [("base", 1.8), ("ir", 1.8)])     # measured (v4): 1.14 and 1.23 px
def test_starter_recovers_the_bundled_pair(isolated_home: Path, monkeypatch: pytest.MonkeyPatch, sample, alias: str,
                                           max_epe: float) -> None:
    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")                    # the package's own manifest
    left, right, gt = sample
    result = StereoMatcher(alias, backend="torch").predict(left, right)
    assert result.metadata["variant"] == alias and result.metadata["weights_sha256"]
    err = np.abs(result.disparity - gt)
    constant_guess = np.abs(np.median(gt) - gt).mean()               # 9.97 px on this pair
    assert err.mean() < max_epe < 0.5 * constant_guess
    assert (err > 3).mean() < 0.11                                   # measured (v4) 6.7 % (base), 6.7 % (ir)
