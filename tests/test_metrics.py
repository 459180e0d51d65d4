from __future__ import annotations

import math

import numpy as np
import pytest

from litematch_sdk.evaluation.metrics import METRIC_KEYS, ErrorCounts, aggregate, error_counts, region_counts

# errors 4 (gt 10: > 3 px and > 5 % -> D1), 4 (gt 100: > 3 px but only 4 % -> not D1), 0.5, 1.0, 0,
# and 20 at an invalid pixel that must not count.
GT = np.array([[10, 100, 2], [50, 4, 20]], np.float32)
PRED = np.array([[14, 104, 2.5], [51, 4, 0]], np.float32)
VALID = np.array([[1, 1, 1], [1, 1, 0]], bool)
NOC = np.array([[1, 0, 1], [1, 1, 1]], bool)


def test_error_counts_hand_computed() -> None:
    c = error_counts(PRED, GT, VALID)
    assert c == ErrorCounts(pixels=5, abs_err=9.5, d1=1, bad=(3, 2, 2, 2, 0))
    m = c.metrics()
    assert m["epe"] == pytest.approx(1.9)
    assert m["d1"] == pytest.approx(20.0)          # the 5 % rule spares the 4 px error at gt 100
    # thresholds are strict: 0.5 px is not bad0.5, 1.0 px is not bad1, 4 px is not bad4
    assert [m[k] for k in ("bad0.5", "bad1", "bad2", "bad3", "bad4")] == pytest.approx([60, 40, 40, 40, 0])


def test_region_counts_noc_is_valid_and_noc() -> None:
    regions = region_counts(PRED, GT, VALID, NOC)
    assert set(regions) == {"all", "noc"}
    noc = regions["noc"].metrics()                  # pixels with errors 4, 0.5, 1.0, 0
    assert regions["noc"].pixels == 4
    assert noc["epe"] == pytest.approx(5.5 / 4)
    assert noc["d1"] == pytest.approx(25.0) and noc["bad0.5"] == pytest.approx(50.0)
    assert set(region_counts(PRED, GT, VALID)) == {"all"}


def test_aggregate_image_mean_vs_pixel_weighted() -> None:
    a = error_counts(PRED, GT, VALID)                                          # 5 px, EPE 1.9, D1 20 %
    b = error_counts(np.array([[18, 10], [0, 0]], np.float32), np.full((2, 2), 10, np.float32),
                     np.array([[1, 1], [0, 0]], bool))                           # 2 px, EPE 4, D1 50 %
    empty = error_counts(PRED, GT, np.zeros_like(VALID))
    image, pixel = aggregate([a, b, empty], "image"), aggregate([a, b, empty], "pixel")
    assert image["epe"] == pytest.approx((1.9 + 4) / 2) and image["d1"] == pytest.approx(35.0)
    assert pixel["epe"] == pytest.approx((9.5 + 8) / 7) and pixel["d1"] == pytest.approx(200 / 7)
    assert set(image) == set(METRIC_KEYS)


def test_empty_mask_gives_nan() -> None:
    m = error_counts(PRED, GT, np.zeros_like(VALID)).metrics()
    assert all(math.isnan(v) for v in m.values())
    assert math.isnan(aggregate([], "image")["epe"]) and math.isnan(aggregate([], "pixel")["d1"])


def test_non_finite_prediction_only_matters_at_valid_pixels() -> None:
    pred = PRED.copy()
    pred[1, 2] = np.nan                              # invalid pixel: ignored
    assert error_counts(pred, GT, VALID).pixels == 5
    pred[0, 0] = np.inf
    with pytest.raises(ValueError, match="1 NaN/inf values at valid pixels.*fill holes"):
        error_counts(pred, GT, VALID)


def test_bad_shapes_and_aggregate_name() -> None:
    with pytest.raises(ValueError, match=r"prediction \(1, 2, 3\).*same HxW shape"):
        error_counts(PRED[None], GT, VALID)
    with pytest.raises(ValueError, match="unknown aggregate 'median'; choose one of image, pixel"):
        aggregate([], "median")
