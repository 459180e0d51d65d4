from __future__ import annotations

import numpy as np
import pytest

from litematch_sdk.data.synthetic import HELDOUT_SEED_BASE, render_pair
from litematch_sdk.evaluation.baselines import fill_holes_kitti, sgbm_disparity
from litematch_sdk.evaluation.metrics import error_counts


def test_fill_holes_row_hand_computed() -> None:
    disp = np.array([[0, 0, 5, 0, 0, 3, 7, 0, 2, 0]], np.float32)
    # border runs take the nearest valid value; inner runs the smaller of their two neighbours
    np.testing.assert_array_equal(fill_holes_kitti(disp, disp > 0), [[5, 5, 5, 3, 3, 3, 7, 2, 2, 2]])


def test_fill_holes_rows_without_valid_pixels_filled_along_columns() -> None:
    disp = np.array([[0, 0, 0], [1, 0, 4], [0, 0, 0], [0, 9, 0], [0, 0, 0]], np.float32)
    out = fill_holes_kitti(disp, disp > 0)
    np.testing.assert_array_equal(out, [[1, 1, 4], [1, 1, 4], [1, 1, 4], [9, 9, 9], [9, 9, 9]])
    assert out.dtype == np.float32


def test_fill_holes_keeps_valid_values_and_zeros_when_nothing_valid() -> None:
    disp = np.array([[2.5, -1, 7.25]], np.float32)
    np.testing.assert_array_equal(fill_holes_kitti(disp, disp >= 0), [[2.5, 2.5, 7.25]])
    np.testing.assert_array_equal(fill_holes_kitti(disp, np.zeros_like(disp, bool)), [[0, 0, 0]])
    with pytest.raises(ValueError, match="same HxW shape"):
        fill_holes_kitti(disp, np.ones((2, 3), bool))


def test_sgbm_beats_zero_prediction_on_a_rendered_pair() -> None:
    s = render_pair(HELDOUT_SEED_BASE + 2, 256, 512)
    disp = sgbm_disparity(s.left, s.right)
    assert disp.shape == s.disp.shape and disp.dtype == np.float32 and np.isfinite(disp).all()
    sgbm = error_counts(disp, s.disp, s.valid).metrics()
    zero = error_counts(np.zeros_like(disp), s.disp, s.valid).metrics()
    assert sgbm["epe"] < 0.2 * zero["epe"]
    assert sgbm["d1"] < 20 < zero["d1"]


def test_sgbm_rejects_non_uint8_rgb() -> None:
    img = np.zeros((32, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="left must be a uint8 HxWx3 RGB image, got float32"):
        sgbm_disparity(img.astype(np.float32), img)
    with pytest.raises(ValueError, match="must have the same shape"):
        sgbm_disparity(img, img[:, :32])
