"""Pictures of a result: colour bars (px and metres), the recorded colour range, the report panel,
through `StereoResult` and `litematch infer` (--colorbar, --vmin/--vmax, --panel, --fx/--baseline)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner, Result
from PIL import Image

from litematch_sdk.camera import StereoRig
from litematch_sdk.cli import main
from litematch_sdk.io import load_image, read_disparity
from litematch_sdk.runtime.result import CONFIDENCE_RANGE, StereoResult
from litematch_sdk.runtime.viz import (
    PNG_TEXT_KEY,
    ColorRange,
    DepthScale,
    Style,
    apply_range,
    colorbar,
    depth_ticks,
    with_colorbar,
)

SAMPLE = Path(__file__).resolve().parents[1] / "examples" / "data"


@pytest.fixture(scope="module")
def sample() -> StereoResult:
    disp, valid = read_disparity(SAMPLE / "disp_gt.pfm")
    return StereoResult(disp, np.clip(disp / 60, 0, 1).astype(np.float32), valid, {})


def test_colorize_records_the_range_it_used(sample: StereoResult) -> None:
    img = sample.colorize("inferno", vmax=50.0)
    lo = float(np.percentile(sample.disparity[sample.valid], 1))
    assert sample.metadata["color_range"] == {"vmin": pytest.approx(lo), "vmax": 50.0, "cmap": "inferno",
                                              "unit": "px", "quantity": "disparity"}
    np.testing.assert_array_equal(img, apply_range(sample.disparity, ColorRange(lo, 50.0, "inferno"), sample.valid))


def test_colorbar_in_pixels_and_in_metres(sample: StereoResult) -> None:
    h, w = sample.disparity.shape
    plain = sample.colorize(vmin=10, vmax=40)
    px = sample.colorize(vmin=10, vmax=40, colorbar=True)
    m = sample.colorize(vmin=10, vmax=40, colorbar=True, fx=700.0, baseline=0.5)
    assert px.shape[0] == m.shape[0] == h and px.shape[1] > w and m.shape[1] > w
    np.testing.assert_array_equal(px[:, :w], plain)
    np.testing.assert_array_equal(m[:, :w], plain)                         # only the labels change
    np.testing.assert_array_equal(px[:, w:], colorbar(ColorRange(10, 40), h))
    assert not np.array_equal(px[:, w:w + 60], m[:, w:w + 60])
    with pytest.raises(ValueError, match="needs both fx"):
        sample.colorize(colorbar=True, fx=700.0)


def test_metre_ticks_are_round_depths_at_their_disparities(sample: StereoResult) -> None:
    # fx * baseline = 350: disparities 40 .. 10 px are depths 8.75 .. 35 m; 7 evenly spaced
    # disparities 40, 35, ..., 10 are 8.75, 10, 11.7, 14, 17.5, 23.3, 35 m, rounded to 2 digits.
    ticks = depth_ticks(ColorRange(10.0, 40.0), DepthScale(700.0, 0.5))
    assert [t for _, t in ticks] == ["8.8", "10", "12", "14", "18", "23", "35"]
    np.testing.assert_allclose([d for d, _ in ticks], [350 / z for z in (8.8, 10, 12, 14, 18, 23, 35)], rtol=1e-3)


def test_panel_with_and_without_depth(sample: StereoResult) -> None:
    h, w = sample.disparity.shape
    three = sample.panel(SAMPLE / "left.png")
    assert three.shape[0] < 1.3 * h and three.shape[1] > 3 * w                # one row of three tiles
    four = sample.panel(SAMPLE / "left.png", fx=700.0, baseline=0.5)
    assert 2 * h < four.shape[0] < 2.6 * h and 2 * w < four.shape[1] < 2.6 * w    # two by two
    left = load_image(SAMPLE / "left.png").astype(np.uint8)
    strip = strip_guess(four, h)
    assert np.array_equal(four[strip:strip + h, :w], left)
    depth_range = sample.metadata["depth_color_range"]
    assert depth_range["unit"] == "m" and depth_range["vmin"] > depth_range["vmax"]   # near gets the warm end
    with pytest.raises(ValueError, match="the left image is 32x32"):
        sample.panel(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match="pass left="):
        sample.panel()
    with_image = StereoResult(sample.disparity, sample.confidence, sample.valid, {}, image=left)
    assert np.array_equal(with_image.panel(), three)                          # the result's own left view
    assert np.array_equal(sample.render(Style(panel=True), SAMPLE / "left.png"), three)


def strip_guess(panel: np.ndarray, h: int) -> int:
    """Height of a panel row's title strip: rows are strip + h tall, 8 px apart."""
    return (panel.shape[0] - 8) // 2 - h


# --------------------------------------------------------------------------- the CLI

@pytest.fixture
def home(isolated_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty working folder holding a small random pair l.png / r.png (see `isolated_home`)."""
    monkeypatch.chdir(tmp_path)
    img = np.random.default_rng(0).integers(0, 255, (64, 96, 3), dtype=np.uint8)
    cv2.imwrite("l.png", img)
    cv2.imwrite("r.png", np.roll(img, -3, axis=1))
    return tmp_path


def infer(*args: str) -> Result:
    return CliRunner().invoke(main, ["infer", "l.png", "r.png", *args, "--random-weights", "--backend", "torch"])


def test_cli_colorbar_fixed_range_in_the_png_text(home: Path) -> None:
    res = infer("-o", "d.png", "--raw", "d.npy", "--colorbar", "--vmin", "2", "--vmax", "30", "--cmap", "magma")
    assert res.exit_code == 0, res.output
    png = Image.open("d.png")
    assert json.loads(png.text[PNG_TEXT_KEY]) == {"vmin": 2.0, "vmax": 30.0, "cmap": "magma", "unit": "px",
                                                  "quantity": "disparity"}
    assert png.size[1] == 64 and png.size[0] > 96
    disp = np.load("d.npy")
    want = StereoResult(disp, disp, np.isfinite(disp)).colorize("magma", 2.0, 30.0, colorbar=True)
    np.testing.assert_array_equal(np.asarray(png.convert("RGB")), want)


def test_cli_panel_with_metres(home: Path) -> None:
    res = infer("-o", "p.png", "--panel", "--fx", "500", "--baseline", "0.1")
    assert res.exit_code == 0, res.output
    panel = np.asarray(Image.open("p.png").convert("RGB"))
    assert panel.shape[0] > 2 * 64 and panel.shape[1] > 2 * 96                  # two rows: depth is there
    assert json.loads(Image.open("p.png").text[PNG_TEXT_KEY])["unit"] == "px"


@pytest.mark.parametrize("args, message", [
    (["--vmin", "5", "--vmax", "5"], "--vmin 5 must be below --vmax 5"),
    (["--fx", "700"], "give --fx and --baseline together"),
    (["--fx", "700", "--baseline", "0.5"], "add --colorbar, --panel, --depth or --ply"),
])
def test_cli_picture_option_errors(home: Path, args: list[str], message: str) -> None:
    res = infer("-o", "d.png", *args)
    assert res.exit_code == 2 and message in res.output and not (home / "d.png").exists()


# --------------------------------------------------------------------------- metres from a calibrated rig

#: A rectified Middlebury-style rig in millimetres: f = 80 px, baseline 250 mm, doffs = 49.5 - 47.5 = 2 px,
#: so depth = 80 * 0.25 m / (d + 2) = 20 / (d + 2) metres.
RIG_TXT = ("cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\ndoffs=2\nbaseline=250\n"
           "width=96\nheight=64\nndisp=64\n")


@pytest.fixture
def mm_rig(tmp_path: Path) -> StereoRig:
    (tmp_path / "calib.txt").write_text(RIG_TXT)
    rig = StereoRig.from_file(tmp_path / "calib.txt")
    assert rig.unit == "mm"
    return rig


def test_metre_ticks_of_a_mm_rig_with_doffs_are_hand_computed(mm_rig: StereoRig) -> None:
    # disparities 38, 33, ..., 8 px are 20/40 .. 20/10 m: 0.5, 0.571, 0.667, 0.8, 1, 1.33, 2 m, rounded to 2 digits,
    # each placed at the disparity of its rounded depth, d = 20 / z - 2.
    scale = DepthScale.of(mm_rig.rectification((96, 64)))
    assert (scale.focal, scale.baseline, scale.doffs, scale.unit) == (80.0, 250.0, 2.0, "mm")
    ticks = depth_ticks(ColorRange(8.0, 38.0), scale)
    labels = ["0.5", "0.57", "0.67", "0.8", "1", "1.3", "2"]
    assert [t for _, t in ticks] == labels
    np.testing.assert_allclose([d for d, _ in ticks], [20 / float(z) - 2 for z in labels], rtol=1e-4)
    np.testing.assert_allclose(scale.metres(np.array([[8.0, 18.0, -2.0]])), [[2.0, 1.0, np.nan]], rtol=1e-6)


def test_a_result_predicted_with_a_rig_labels_its_bar_and_panel_in_metres(mm_rig: StereoRig) -> None:
    rng_ = np.random.default_rng(1)
    disp = rng_.uniform(8, 38, (64, 96)).astype(np.float32)
    image = rng_.integers(0, 255, (64, 96, 3), dtype=np.uint8)
    plain = StereoResult(disp, disp / 38, disp > 0, {}, image=image)
    rigged = StereoResult(disp, disp / 38, disp > 0, {}, image=image, rectification=mm_rig.rectification((96, 64)))
    bar = rigged.colorize(vmin=8, vmax=38, colorbar=True)
    img = apply_range(disp, ColorRange(8, 38), disp > 0)
    np.testing.assert_array_equal(bar, with_colorbar(img, ColorRange(8, 38), depth_ticks(ColorRange(8, 38), DepthScale(
        80, 250, 2, "mm")), title="m"))
    assert not np.array_equal(bar, plain.colorize(vmin=8, vmax=38, colorbar=True))       # pixels without the rig
    assert not np.array_equal(bar, plain.colorize(vmin=8, vmax=38, colorbar=True, fx=80, baseline=0.25))  # doffs 0
    four = rigged.panel()
    assert plain.panel().shape[0] < 2 * 64 < four.shape[0]                                 # the rig adds a depth row
    px_tile = plain.colorize(colorbar=True)                          # the panel's disparity tile keeps its px bar
    x = max(96, with_colorbar(apply_range(disp / 38, CONFIDENCE_RANGE), CONFIDENCE_RANGE).shape[1]) + 8
    strip = strip_guess(four, 64)
    np.testing.assert_array_equal(four[strip:strip + 64, x:x + px_tile.shape[1]], px_tile)
    depth_range = rigged.metadata["depth_color_range"]
    lo, hi = np.percentile(20 / (disp + 2), [1, 99])
    assert depth_range["unit"] == "m" and depth_range["vmin"] == pytest.approx(hi, rel=1e-5)
    assert depth_range["vmax"] == pytest.approx(lo, rel=1e-5)


def test_cli_calib_labels_the_bar_in_metres_and_the_panel_gets_depth(home: Path) -> None:
    Path("calib.txt").write_text(RIG_TXT)
    res = infer("-o", "d.png", "--raw", "d.npy", "--calib", "calib.txt", "--colorbar", "--vmin", "2", "--vmax", "30")
    assert res.exit_code == 0, res.output
    disp = np.load("d.npy")
    rng = ColorRange(2.0, 30.0)
    want = with_colorbar(apply_range(disp, rng, np.isfinite(disp)), rng,
                         depth_ticks(rng, DepthScale(80.0, 250.0, 2.0, "mm")), title="m")
    np.testing.assert_array_equal(np.asarray(Image.open("d.png").convert("RGB")), want)
    res = infer("-o", "p.png", "--calib", "calib.txt", "--panel")
    assert res.exit_code == 0, res.output
    assert np.asarray(Image.open("p.png")).shape[0] > 2 * 64                    # two rows: the depth tile is there
    res = infer("-o", "x.png", "--calib", "calib.txt", "--colorbar", "--fx", "80", "--baseline", "0.25")
    assert res.exit_code == 2 and "drop --fx/--baseline" in res.output and not Path("x.png").exists()


def test_cli_panel_depth_tile_drops_what_min_and_max_depth_drop(home: Path) -> None:
    # The depth tile once ignored --min-depth/--max-depth (bar past the limit, pixels the depth
    # file and the PLY dropped still coloured). Read the tile back: black exactly where the depth file is NaN.
    Path("calib.txt").write_text(RIG_TXT)
    torch.manual_seed(0)                        # both runs build the same random model (in-process CLI)
    res = infer("-o", "d.png", "--raw", "d.npy", "--calib", "calib.txt")
    assert res.exit_code == 0, res.output
    full = 20_000 / (np.load("d.npy") + 2)                                    # mm: 80 px * 250 mm / (d + 2)
    lo, hi = np.nanpercentile(full, [20, 70])                                # drops some of both ends
    torch.manual_seed(0)
    res = infer("-o", "p.png", "--calib", "calib.txt", "--panel", "--depth", "z.npy", "--ply", "c.ply",
                "--min-depth", f"{lo:.3f}", "--max-depth", f"{hi:.3f}")
    assert res.exit_code == 0, res.output
    depth = np.load("z.npy")                                                  # mm, NaN outside the range
    kept = np.isfinite(depth)
    assert 0.2 * kept.size < kept.sum() < 0.8 * kept.size
    assert np.nanmin(depth) >= float(f"{lo:.3f}") and np.nanmax(depth) <= float(f"{hi:.3f}")
    panel = np.asarray(Image.open("p.png").convert("RGB"))
    strip = strip_guess(panel, 64)
    conf_tile_w = 96 + colorbar(CONFIDENCE_RANGE, 64).shape[1]               # column 0: left, confidence
    y, x = 2 * strip + 64 + 8, max(96, conf_tile_w) + 8                       # row 1, column 1: the depth tile
    tile = panel[y:y + 64, x:x + 96]
    np.testing.assert_array_equal(tile.max(axis=2) == 0, ~kept)              # black = left out, nothing else
    z_m = depth / 1000                                # the colours (and the bar) span the kept depths' percentiles
    near_far = np.percentile(z_m[kept], [1, 99])
    want = apply_range(z_m, ColorRange(float(near_far[1]), float(near_far[0]), "turbo", "m", "depth"))
    assert np.mean(np.abs(want[kept].astype(int) - tile[kept].astype(int)) <= 3) > 0.99   # the kept pixels' colours
