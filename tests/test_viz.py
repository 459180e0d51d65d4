from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from PIL import Image

from litematch_sdk.io import save_image
from litematch_sdk.runtime.viz import (
    PNG_TEXT_KEY,
    ColorRange,
    apply_range,
    color_range,
    colorbar,
    colorize,
    default_ticks,
    nice_ticks,
    panel,
    png_text,
    with_colorbar,
)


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


def test_color_range_is_robust_or_fixed_and_checked() -> None:
    values = np.concatenate([np.arange(101, dtype=np.float32), [np.nan, 1e6]])
    valid = np.ones(values.shape, bool)
    valid[-1] = False                                       # the outlier is masked out
    assert color_range(values, valid) == ColorRange(1.0, 99.0, "turbo", "px", "disparity")
    assert color_range(values, valid, vmax=50.0).vmax == 50.0 and color_range(values, valid, vmax=50.0).vmin == 1.0
    assert color_range(np.full(4, np.nan)) == ColorRange(0.0, 1.0)
    with pytest.raises(ValueError, match="vmin and vmax are both 3"):
        color_range(values, vmin=3, vmax=3)
    with pytest.raises(ValueError, match="vmax must be a finite number"):
        color_range(values, vmax=float("inf"))
    with pytest.raises(ValueError, match="unknown colour map 'nope'"):
        color_range(values, cmap="nope")


def test_reversed_range_runs_the_colour_map_backwards() -> None:
    d = np.array([[2.0, 10.0]])
    fwd, back = apply_range(d, ColorRange(2.0, 10.0)), apply_range(d, ColorRange(10.0, 2.0))
    assert back[0, 0].tolist() == fwd[0, 1].tolist() == _cv2_rgb(255, cv2.COLORMAP_TURBO)
    assert back[0, 1].tolist() == fwd[0, 0].tolist() == _cv2_rgb(0, cv2.COLORMAP_TURBO)


@pytest.mark.parametrize("lo, hi, count, want", [
    (4.55, 48.2, 6, [10, 20, 30, 40]),
    (0.0, 1.0, 6, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]),
    (97.0, 99.0, 2, [97.0, 99.0]),                       # no two round values fit: the ends
    (3.0, 3.0, 4, [3.0]),
])
def test_nice_ticks(lo: float, hi: float, count: int, want: list[float]) -> None:
    assert nice_ticks(lo, hi, count) == pytest.approx(want)


def test_default_ticks_decimals_follow_the_spacing() -> None:
    assert [t for _, t in default_ticks(ColorRange(0.0, 1.0), 6)] == ["0.0", "0.2", "0.4", "0.6", "0.8", "1.0"]
    assert [t for _, t in default_ticks(ColorRange(4.5, 48.2), 6)] == ["10", "20", "30", "40"]


def test_colorbar_runs_from_vmax_at_the_top_to_vmin_at_the_bottom() -> None:
    rng = ColorRange(0.0, 100.0)
    bar = colorbar(rng, 200)
    assert bar.dtype == np.uint8 and bar.shape[0] == 200 and 30 < bar.shape[1] < 120
    column = bar[:, 4 + 2]                                  # inside the bar, left of its border
    coloured = np.nonzero(np.ptp(column.astype(int), axis=1) > 40)[0]       # not white, black or grey text
    assert coloured[-1] - coloured[0] > 150
    top, bottom = column[coloured[0]], column[coloured[-1]]
    assert np.abs(top.astype(int) - _cv2_rgb(255, cv2.COLORMAP_TURBO)).max() <= 12
    assert np.abs(bottom.astype(int) - _cv2_rgb(0, cv2.COLORMAP_TURBO)).max() <= 12
    assert (bar[:, -20:] < 128).any()                       # labels are drawn to the right
    with pytest.raises(ValueError, match="at least"):
        colorbar(rng, 12)


def test_with_colorbar_keeps_the_image_and_adds_the_bar() -> None:
    img = np.full((64, 128, 3), 7, np.uint8)
    out = with_colorbar(img, ColorRange(0.0, 5.0))
    assert out.shape[0] == 64 and out.shape[1] > 128 and np.all(out[:, :128] == 7)


def test_panel_lays_tiles_in_columns_under_titles() -> None:
    a, b, c = (np.full((40, w, 3), v, np.uint8) for w, v in ((60, 10), (80, 20), (70, 30)))
    out = panel([("a", a), ("b", b), ("c", c)], columns=2)
    strip = (out.shape[0] - 8) // 2 - 40                   # two rows of title strip + tile, 8 px apart
    assert out.shape[1] == 70 + 8 + 80 and strip > 5        # column widths: max(a, c) = 70 and b = 80
    assert np.all(out[strip:strip + 40, :60] == 10) and np.all(out[strip:strip + 40, 78:158] == 20)
    assert np.all(out[strip:strip + 40, 60:78] == 255)      # a is padded to its column, then the gap
    assert np.all(out[-40:, :70] == 30) and np.all(out[-40:, 78:] == 255)
    with pytest.raises(ValueError, match="at least one tile"):
        panel([], columns=2)


def test_png_text_round_trips_the_colour_range(tmp_path) -> None:
    rng = ColorRange(1.5, 42.0, "inferno")
    path = save_image(tmp_path / "c.png", np.zeros((4, 4, 3), np.uint8), text=png_text(rng.as_dict()))
    assert json.loads(Image.open(path).text[PNG_TEXT_KEY]) == rng.as_dict()
    jpg = save_image(tmp_path / "c.jpg", np.zeros((4, 4, 3), np.uint8), text=png_text(rng.as_dict()))
    assert jpg.is_file()                                    # no text chunk in a JPEG, and no error
