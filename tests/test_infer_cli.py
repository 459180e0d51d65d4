"""`litematch infer`: one pair, batches, and user errors (clear message, no traceback, nothing written)."""
from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner, Result

from helpers import write_pair
from litematch_sdk.cli import main
from litematch_sdk.io import read_disparity
from litematch_sdk.model import build_model
from litematch_sdk.weights import add_entry, save_checkpoint


@pytest.fixture(autouse=True)
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An empty manifest and cache; work in tmp_path; one torch thread (2-core CI)."""
    (tmp_path / "manifest").mkdir()
    monkeypatch.setenv("LITEMATCH_MANIFEST_DIR", str(tmp_path / "manifest"))
    monkeypatch.setenv("LITEMATCH_HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield tmp_path
    torch.set_num_threads(threads)


def infer(*args: str) -> Result:
    return CliRunner().invoke(main, ["infer", *args])


def assert_user_error(res: Result, message: str) -> None:
    """Exit code 1 from a ClickException (not an uncaught exception), with `message` on stderr."""
    assert res.exit_code == 1 and isinstance(res.exception, SystemExit), res.output
    assert message in res.stderr and "Traceback" not in res.output


def test_one_pair_writes_colour_raw_confidence_and_panel(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    res = infer("l.png", "r.png", "-o", "out/disp.png", "--raw", "out/disp.pfm", "--confidence", "out/conf.png",
                "--panel", "--random-weights")
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines() == ["wrote out/disp.pfm", "wrote out/conf.png", "wrote out/disp.png"]
    assert "UNTRAINED random weights" in res.stderr
    panel = cv2.imread("out/disp.png", cv2.IMREAD_UNCHANGED)
    strip = panel.shape[0] - 61                   # the panel: left, disparity and confidence under titles
    assert 0 < strip < 61 and panel.shape[1] > 3 * 93 and panel.dtype == np.uint8
    np.testing.assert_array_equal(panel[strip:, :93], cv2.imread("l.png"))
    disp, valid = read_disparity("out/disp.pfm")
    assert disp.shape == (61, 93) and valid.any()
    assert cv2.imread("out/conf.png", cv2.IMREAD_UNCHANGED).shape == (61, 93)
    assert sorted(p.name for p in (home / "out").iterdir()) == ["conf.png", "disp.pfm", "disp.png"]


def test_scale_keeps_the_input_size(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png", 64, 96)
    res = infer("l.png", "r.png", "-o", "d.png", "--raw", "d.npy", "--scale", "0.5", "--random-weights")
    assert res.exit_code == 0, res.output
    assert np.load("d.npy").shape == (64, 96)


def test_batch_dirs_skip_a_bad_pair_and_exit_1(home: Path) -> None:
    for name in ("a", "b", "c"):
        write_pair(home / "L" / f"{name}.png", home / "R" / f"{name}.png", seed=ord(name))
    (home / "R" / "b.png").write_bytes(b"not a png")
    res = infer("--left-dir", "L", "--right-dir", "R", "-o", "OUT", "--raw", ".npy", "--random-weights")
    assert res.exit_code == 1
    assert "R/b.png" in res.stderr and "corrupt" in res.stderr and "1 of 3 pairs failed" in res.stderr
    assert "wrote 2 of 3 results to OUT" in res.stdout
    assert "infer" not in res.stderr.splitlines()          # no progress bar label when stderr is not a terminal
    assert sorted(p.name for p in (home / "OUT").iterdir()) == ["a.png", "a_disp.npy", "c.png", "c_disp.npy"]


def test_batch_globs_are_sorted_and_zipped(home: Path) -> None:
    for i in (2, 1):
        write_pair(home / "left" / f"im{i}_L.png", home / "right" / f"im{i}_R.png", seed=i)
    res = infer("--left-glob", "left/*.png", "--right-glob", "right/*.png", "-o", "OUT", "--random-weights")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (home / "OUT").iterdir()) == ["im1.png", "im2.png"]         # the pair keys


def test_batch_outputs_are_named_after_the_pair_key(home: Path) -> None:
    """P0_left + p0_right write p0.png and p0_disp.npy (not p0_left_disp.npy); Middlebury's
    scene/im0 + scene/im1 write scene.png (every left was im0 before, a clash)."""
    write_pair(home / "L" / "p0_left.png", home / "R" / "p0_right.png")
    res = infer("--left-dir", "L", "--right-dir", "R", "-o", "OUT", "--raw", ".npy", "--random-weights")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (home / "OUT").iterdir()) == ["p0.png", "p0_disp.npy"]
    for scene in ("a", "b"):
        write_pair(home / "mb" / scene / "im0.png", home / "mb" / scene / "im1.png")
    res = infer("--left-glob", "mb/*/im0.png", "--right-glob", "mb/*/im1.png", "-o", "MB", "--random-weights")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (home / "MB").iterdir()) == ["a.png", "b.png"]


def test_batch_glob_file_without_a_partner_is_reported(home: Path) -> None:
    write_pair(home / "left" / "a.png", home / "right" / "a.png")
    write_pair(home / "left" / "b.png", home / "other" / "b.png")
    res = infer("--left-glob", "left/*.png", "--right-glob", "right/*.png", "-o", "OUT", "--random-weights")
    assert_user_error(res, "left/b.png: no right image with the key 'b'")
    assert "wrote 1 of 2 results to OUT" in res.stdout and sorted(p.name for p in (home / "OUT").iterdir()) == ["a.png"]


def test_missing_and_corrupt_files_write_nothing(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    assert_user_error(infer("l.png", "nope.png", "-o", "o.png", "--random-weights"), "file not found: nope.png")
    (home / "bad.png").write_bytes(b"\x89PNG\r\n")
    assert_user_error(infer("l.png", "bad.png", "-o", "o.png", "--raw", "o.pfm", "--random-weights"), "corrupt")
    write_pair(home / "s.png", home / "s2.png", 64, 96)
    assert_user_error(infer("l.png", "s.png", "-o", "o.png", "--random-weights"),
                      "left image is 93x61 (WxH) but right image is 96x64")
    assert not (home / "o.png").exists() and not (home / "o.pfm").exists()


def test_unknown_model_lists_the_valid_names(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    ckpt = save_checkpoint(home / "tiny.pt", build_model("base"))
    add_entry(ckpt, name="tiny-base", variant="base", aliases=["tb"])
    assert_user_error(infer("l.png", "r.png", "-o", "o.png", "--model", "nope"),
                      "unknown checkpoint 'nope'; valid names: tiny-base (aliases: tb)")
    assert infer("l.png", "r.png", "-o", "o.png", "--model", "tb", "--backend", "torch").exit_code == 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_absent(home: Path) -> None:
    write_pair(home / "l.png", home / "r.png")
    res = infer("l.png", "r.png", "-o", "o.png", "--device", "cuda", "--backend", "torch", "--random-weights")
    assert_user_error(res, "torch sees no CUDA GPU")
    assert not (home / "o.png").exists()


def test_onnxruntime_missing(home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    write_pair(home / "l.png", home / "r.png")
    res = infer("l.png", "r.png", "-o", "o.png", "--backend", "onnxruntime", "--random-weights")
    assert_user_error(res, "pip install onnxruntime")


@pytest.mark.parametrize("args, message", [
    (["-o", "o.gif"], "-o o.gif: unsupported extension '.gif'"),
    (["-o", "o.png", "--raw", "o.tif"], "--raw o.tif: unsupported extension '.tif'"),
    (["-o", "o.png", "--cmap", "rainbowz"], "unknown colour map 'rainbowz'"),
])
def test_bad_options_are_refused_before_running(home: Path, args: list[str], message: str) -> None:
    assert_user_error(infer("l.png", "r.png", *args, "--random-weights"), message)


@pytest.mark.parametrize("args", [[], ["l.png"], ["l.png", "r.png", "--left-dir", "L"],
                                  ["l.png", "r.png", "--scale", "0.5", "--max-side", "64"]])
def test_usage_errors(args: list[str]) -> None:
    res = infer(*args, "-o", "o.png")
    assert res.exit_code == 2 and "Traceback" not in res.output


def test_local_search_refines_the_network_disparity_at_full_resolution(home: Path) -> None:
    from litematch_sdk.io import load_image
    from litematch_sdk.runtime.local_search import local_search

    write_pair(home / "l.png", home / "r.png", 64, 96)
    res = infer("l.png", "r.png", "-o", "a.png", "--raw", "plain.npy", "--no-local-search", "--random-weights")
    assert res.exit_code == 0, res.output
    res = infer("l.png", "r.png", "-o", "b.png", "--raw", "searched.npy", "--local-search", "--random-weights")
    assert res.exit_code == 0, res.output
    want, _ = local_search(load_image("l.png").astype(np.float32), load_image("r.png").astype(np.float32),
                           np.load("plain.npy"))
    np.testing.assert_allclose(np.load("searched.npy"), want, atol=1e-5)
    assert not np.array_equal(np.load("searched.npy"), np.load("plain.npy"))
