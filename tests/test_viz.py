from __future__ import annotations

import cv2
import numpy as np
import pytest

from litematch_sdk.viz import colorize, side_by_side


def _cv2_rgb(level: int, cmap: int) -> list[int]:
    return cv2.applyColorMap(np.array([[level]], np.uint8), cmap)[0, 0, ::-1].tolist()


def test_colorize_endpoints_are_rgb() -> None:
    out = colorize(np.array([[0.0, 0.5, 1.0]]), vmin=0.0, vmax=1.0)
    assert out.dtype == np.uint8 and out.shape == (1, 3, 3)
    assert out[0, 0].tolist() == _cv2_rgb(0, cv2.COLORMAP_TURBO)
    assert out[0, 1].tolist() == _cv2_rgb(128, cv2.COLORMAP_TURBO)
    assert out[0, 2].tolist() == _cv2_rgb(255, cv2.COLORMAP_TURBO)
    assert out[0, 0, 2] > out[0, 0, 0] and out[0, 2, 0] > out[0, 2, 2]   # turbo: blue low, red high


def test_colorize_clips_and_other_cmap() -> None:
    out = colorize(np.array([[-5.0, 50.0]]), cmap="INFERNO", vmin=0.0, vmax=10.0)
    assert out[0].tolist() == [_cv2_rgb(0, cv2.COLORMAP_INFERNO), _cv2_rgb(255, cv2.COLORMAP_INFERNO)]


def test_colorize_robust_default_range_ignores_outliers() -> None:
    disp = np.concatenate([np.arange(100, dtype=np.float32), [1e6]]).reshape(1, -1)
    lo, hi = np.percentile(disp, [1, 99])
    assert np.array_equal(colorize(disp), colorize(disp, vmin=lo, vmax=hi))
    assert colorize(disp)[0, 50].tolist() != colorize(disp)[0, 0].tolist()   # not washed out by 1e6


def test_colorize_invalid_pixels() -> None:
    disp = np.array([[1.0, np.nan, np.inf, 3.0]])
    valid = np.array([[True, True, True, False]])
    out = colorize(disp, valid=valid, vmin=0, vmax=4, invalid_color=(1, 2, 3))
    assert [p.tolist() for p in out[0, 1:]] == [[1, 2, 3]] * 3
    assert out[0, 0].tolist() == _cv2_rgb(64, cv2.COLORMAP_TURBO)
    assert np.all(colorize(np.full((2, 2), np.nan), invalid_color=(9, 9, 9)) == 9)


def test_colorize_errors() -> None:
    with pytest.raises(ValueError, match="unknown colour map 'nope'.*turbo"):
        colorize(np.ones((2, 2)), cmap="nope")
    with pytest.raises(ValueError, match="HxW"):
        colorize(np.ones((1, 1, 2, 2)))
    with pytest.raises(ValueError, match="valid mask shape"):
        colorize(np.ones((2, 2)), valid=np.ones((3, 3), bool))


def test_side_by_side() -> None:
    left = np.full((4, 5, 3), 10.4, np.float32)
    colored = np.full((4, 6, 3), 200, np.uint8)
    panel = side_by_side(left, colored)
    assert panel.dtype == np.uint8 and panel.shape == (4, 11, 3)
    assert np.all(panel[:, :5] == 10) and np.all(panel[:, 5:] == 200)
    with pytest.raises(ValueError, match="height 4 differs from disparity height 3"):
        side_by_side(left, colored[:3])
