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


#: The starters' disparity on the bundled pair's top-left 128x256 (one torch thread), recorded before the
#: IR convention switches existed: its mean and every (16 i, 32 i) pixel. Bit-identical where recorded.
GOLDEN = {"litematch-base-synth-v5": (34.41814041137695, [14.795209884643555, 17.44143295288086, 33.62507629394531,
                                                          39.34640121459961, 35.59579086303711, 38.56888961791992,
                                                          15.488290786743164, 26.182554244995117]),
          "ir": (34.73542022705078, [17.82258415222168, 16.041288375854492, 34.00652313232422, 39.44325637817383,
                                     36.433589935302734, 38.65679168701172, 23.897045135498047, 34.021427154541016])}


@pytest.mark.parametrize("alias", ["litematch-base-synth-v5", "ir"])
def test_starters_predict_as_before_the_convention_switches(isolated_home: Path, monkeypatch: pytest.MonkeyPatch,
                                                            sample, alias: str) -> None:
    import torch

    from litematch_sdk.weights import load_model

    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")
    left, right, _ = sample
    crop = [torch.from_numpy(a[:128, :256].astype(np.float32)).permute(2, 0, 1)[None].contiguous()
            for a in (left, right)]
    model, _ = load_model(alias)
    with torch.no_grad():
        d = model.infer(*crop)[0][0, 0]
    mean, pixels = GOLDEN[alias]
    assert abs(float(d.mean()) - mean) < 2e-5
    np.testing.assert_allclose([float(d[16 * i, 32 * i]) for i in range(8)], pixels, rtol=0, atol=2e-5)


def test_fft_highpass_keeps_the_shipped_output(isolated_home: Path, monkeypatch: pytest.MonkeyPatch, sample) -> None:
    """torch runs the high-pass through torch.fft, graphs through its matmul form. On the shipped base
    weights and the bundled pair the FFT form's disparity is within 1e-4 px of the exact (float64) filter's,
    closer than the matmul form's float32 rounding leaves it (measured 5e-5 against 2e-4 px), so the two
    forms differ by that rounding alone: at most 3e-4 px, 2e-6 px on average."""
    from litematch_sdk.model import highpass, litematch

    monkeypatch.delenv("LITEMATCH_MANIFEST_DIR")
    left, right, _ = sample
    matcher = StereoMatcher("litematch-base-synth-v5", backend="torch")     # the figures above are v5's
    disp = {}
    for form in (highpass.highpass_fft, highpass.highpass_matmul, highpass.highpass_fft_reference):
        monkeypatch.setattr(litematch, "highpass", form)
        disp[form.__name__] = matcher.predict(left, right).disparity
    fft, matmul, exact = (disp[k] for k in ("highpass_fft", "highpass_matmul", "highpass_fft_reference"))
    assert np.isfinite(fft).all() and np.abs(fft - exact).max() < 1e-4
    assert np.abs(fft - matmul).max() < 3e-4 and np.abs(fft - matmul).mean() < 1e-5
