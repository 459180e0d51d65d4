"""Left-right consistency, confidence and speckle filters against hand-computed masks and the generator's occlusions."""
from __future__ import annotations

import numpy as np
import pytest

from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.runtime.validity import ValidityOptions, lr_consistent, speckle_free


def toy_scene(h: int = 4, w: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Background at d=4, a foreground band at left columns [20, 30) with d=12: (left, right) disparity.

    In the right view the band sits at [8, 18); the background left pixels at [12, 20) map into it
    (x - 4 in [8, 16)): they are occluded, as are the first 4 columns (their match is off-image).
    """
    dl = np.full((h, w), 4.0, np.float32)
    dl[:, 20:30] = 12.0
    dr = np.full((h, w), 4.0, np.float32)
    dr[:, 8:18] = 12.0
    return dl, dr


def right_disparity(disp: np.ndarray) -> np.ndarray:
    """The right view's disparity of an exact left disparity: a z-buffered forward warp (nearest pixel)."""
    h, w = disp.shape
    dr = np.full((h, w), -np.inf, np.float32)
    xr = np.rint(np.arange(w)[None, :] - disp).astype(int)
    rows = np.broadcast_to(np.arange(h)[:, None], disp.shape)
    ok = (xr >= 0) & (xr < w)
    np.maximum.at(dr, (rows[ok], xr[ok]), disp[ok])
    return dr


def test_lr_check_marks_exactly_the_occluded_band_of_a_toy_scene() -> None:
    dl, dr = toy_scene()
    bad_columns = np.flatnonzero(~lr_consistent(dl, dr, 1.0).all(axis=0))
    np.testing.assert_array_equal(bad_columns, [*range(0, 4), *range(12, 20)])


def test_lr_check_tolerates_disagreement_up_to_the_threshold() -> None:
    dl, dr = toy_scene()
    noisy = dr + np.float32(0.75)
    assert lr_consistent(dl, noisy, 1.0)[:, 30:].all()
    assert not lr_consistent(dl, noisy, 0.5)[:, 30:].any()


def test_lr_check_recovers_the_generators_occlusion_mask() -> None:
    s = render_pair(3, 240, 320, max_disp=48, photometric=False)
    inconsistent = ~lr_consistent(s.disp, right_disparity(s.disp), 1.0)
    occluded = s.valid & ~s.noc
    recall = (inconsistent & occluded).sum() / occluded.sum()
    precision = (inconsistent & occluded).sum() / inconsistent.sum()
    assert occluded.mean() > 0.02                      # the scene has occlusions to find
    assert recall > 0.93 and precision > 0.98          # measured: 0.954 and 0.995


def test_speckle_filter_drops_small_islands_only() -> None:
    d = np.full((6, 8), 10.0, np.float32)
    d[2, 2:4] = 50.0                                   # a 2-pixel island
    d[4, 5] = 10.8                                     # within max_diff of its neighbours: part of the field
    valid = np.ones_like(d, bool)
    kept = speckle_free(d, valid, max_size=2)
    np.testing.assert_array_equal(np.argwhere(~kept), [[2, 2], [2, 3]])
    assert speckle_free(d, valid, max_size=1).all()    # an island of 2 is bigger than 1
    valid[:, 4] = False                                # invalid pixels cut the field in two blobs of 24 and 16
    kept = speckle_free(np.where(valid, d, np.nan), valid, max_size=20)
    assert not kept[:, 5:].any() and kept[:, :2].all() and not kept[:, 4].any()


def test_options_apply_the_filters_in_order_and_report_the_share_kept() -> None:
    dl, dr = toy_scene()
    conf = np.full(dl.shape, 0.9, np.float32)
    conf[:, 35:] = 0.2
    dl[0, 0] = np.nan
    valid, report = ValidityOptions(lr_check=1.0, min_confidence=0.5).apply(dl, conf, dr)
    want = np.ones(dl.shape, bool)
    want[:, :4] = want[:, 12:20] = want[:, 35:] = False
    np.testing.assert_array_equal(valid, want)
    assert report["kept"] == pytest.approx({"disparity>0": 159 / 160, "min_confidence": 35 / 40 - 1 / 160,
                                            "lr_check": 23 / 40})
    assert report["lr_check"] == 1.0 and report["speckle_size"] is None


@pytest.mark.parametrize("kw, match", [({"lr_check": 0.0}, "left-right check threshold must be > 0"),
                                       ({"min_confidence": 1.5}, r"min_confidence must be in \[0, 1\]"),
                                       ({"speckle_size": 2.5}, "speckle size must be a whole number")])
def test_bad_options_are_refused(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ValidityOptions(**kw)


def test_lr_check_without_the_right_disparity_is_an_error() -> None:
    dl, _ = toy_scene()
    with pytest.raises(ValueError, match="needs the right view's disparity"):
        ValidityOptions(lr_check=1.0).apply(dl, np.ones_like(dl))
