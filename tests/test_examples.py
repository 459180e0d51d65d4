"""Each example runs end to end in a subprocess, on 64x128 crops of the sample pair, with random weights."""
import os
import re
import runpy
import subprocess
import sys
from pathlib import Path
from unittest import mock

import cv2
import numpy as np
import pytest
from PIL import Image

from litematch_sdk.evaluation.metrics import error_counts
from litematch_sdk.geometry.pointcloud import depth_to_points
from litematch_sdk.io import load_image, read_disparity, read_pfm, save_image, write_disparity

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DATA = EXAMPLES / "data"
H, W = 64, 128
RANDOM = ("--random-weights", "--backend", "torch")
NO_WEIGHTS = ("checkpoint file not found: /nonexistent.pt; check the path, or pass a manifest name "
              "(see `litematch weights list`)")


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Keep the relative output paths of examples run in-process out of the checkout."""
    monkeypatch.chdir(tmp_path)


def run(tmp_path: Path, name: str, *args: object) -> subprocess.CompletedProcess:
    env = {**os.environ, "LITEMATCH_HOME": str(tmp_path / "home"), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), *map(str, args)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)


def ok(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def crop(name: str, x: int = 0) -> np.ndarray:
    return load_image(DATA / name)[100:100 + H, x:x + W].astype(np.uint8)


@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("pair")
    paths = {"left": d / "left.png", "right": d / "right.png", "gt": d / "gt.pfm"}
    save_image(paths["left"], crop("left.png"))
    save_image(paths["right"], crop("right.png"))
    write_disparity(paths["gt"], read_disparity(DATA / "disp_gt.pfm")[0][100:100 + H, :W])
    return paths


def png_size(path: Path) -> tuple[int, int]:
    with Image.open(path) as im:
        assert (im.format, im.mode) == ("PNG", "RGB")
        return im.size


def test_quickstart_saves_both_outputs_and_reports_accuracy_of_what_it_saved(tmp_path, pair):
    out = ok(run(tmp_path, "quickstart", "--left", pair["left"], "--right", pair["right"], "--gt", pair["gt"],
                 "--out", "res", *RANDOM))
    assert "backend torch on cpu, 128x64 px" in out
    assert png_size(tmp_path / "res" / "disparity.png") == (W, H)
    pred, _ = read_disparity(tmp_path / "res" / "disparity.pfm")
    gt, valid = read_disparity(pair["gt"])
    epe, d1 = map(float, re.search(r"EPE ([0-9.]+) px, D1 ([0-9.]+) %", out).groups())
    want = error_counts(pred, gt, valid).metrics()
    assert epe == pytest.approx(want["epe"], abs=1e-4) and d1 == pytest.approx(want["d1"], abs=0.01)


def test_depth_and_pointcloud_writes_the_back_projected_valid_pixels(tmp_path, pair):
    out = ok(run(tmp_path, "depth_and_pointcloud", "--left", pair["left"], "--right", pair["right"], "--fx", 100,
                 "--baseline", 0.5, "--max-depth", 1000, "-o", "cloud.ply", "--depth-out", "depth.pfm", *RANDOM))
    depth = read_pfm(tmp_path / "depth.pfm")
    points, mask = depth_to_points(depth, 100, 100, (W - 1) / 2, (H - 1) / 2, max_depth=1000)
    assert len(points) > 0 and f"{len(points)} of {H * W} pixels" in out
    data = (tmp_path / "cloud.ply").read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    assert b"format binary_little_endian 1.0" in data[:end] and f"element vertex {len(points)}".encode() in data
    v = np.frombuffer(data, offset=end, dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    np.testing.assert_array_equal(v["p"], points)
    np.testing.assert_array_equal(v["c"], crop("left.png")[mask])


def test_folder_mode_colours_each_same_named_pair(tmp_path):
    for side, name in (("L", "left.png"), ("R", "right.png")):
        for stem, x in (("a", 0), ("b", 200)):
            save_image(tmp_path / side / f"{stem}.png", crop(name, x))
    save_image(tmp_path / "L" / "only_left.png", crop("left.png"))
    ok(run(tmp_path, "folder_or_video", "--left-dir", "L", "--right-dir", "R", "--out", "out", *RANDOM))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.png", "b.png"]
    assert {png_size(p) for p in (tmp_path / "out").iterdir()} == {(W, H)}


def test_video_mode_splits_frames_and_writes_pngs_and_a_video(tmp_path):
    writer = cv2.VideoWriter(str(tmp_path / "sbs.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 5, (2 * W, H))
    for x in (0, 8, 16):
        writer.write(np.concatenate([crop("left.png", x), crop("right.png", x)], axis=1)[:, :, ::-1].copy())
    writer.release()
    ok(run(tmp_path, "folder_or_video", "--video", "sbs.mp4", "--out", "out", "--out-video", "disp.mp4",
           "--max-frames", 2, *RANDOM))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["frame_000000.png", "frame_000001.png"]
    assert {png_size(p) for p in (tmp_path / "out").iterdir()} == {(W, H)}
    cap = cv2.VideoCapture(str(tmp_path / "disp.mp4"))
    shapes = []
    while (frame := cap.read()[1]) is not None:
        shapes.append(frame.shape)
    assert shapes == [(H, W, 3)] * 2
    assert not list(tmp_path.glob(".*tmp*")), "temporary file left behind"


def test_missing_weights_exits_1_with_one_line(tmp_path):
    proc = run(tmp_path, "quickstart", "--model", "/nonexistent.pt", "--backend", "torch")
    assert (proc.returncode, proc.stdout) == (1, "")
    assert proc.stderr.strip().splitlines() == [f"error: {NO_WEIGHTS}"]


def run_inline(name: str, *args: object) -> SystemExit:
    """Run an example in this process (cheap: torch is already imported) and return how it exited."""
    with pytest.raises(SystemExit) as exc, mock.patch.object(sys, "argv", [name, *map(str, args)]):
        runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name="__main__")
    return exc.value


@pytest.mark.parametrize("name, args", [
    ("depth_and_pointcloud", ("--fx", 100, "--baseline", 0.1)),
    ("folder_or_video", ("--left-dir", "L", "--right-dir", "R", "--out", "out")),
])
def test_missing_weights_is_reported_not_raised(name, args):
    assert run_inline(name, *args, "--model", "/nonexistent.pt", "--backend", "torch").code == f"error: {NO_WEIGHTS}"


@pytest.mark.parametrize("name", ["quickstart", "depth_and_pointcloud", "folder_or_video"])
def test_help_lists_the_common_options(capsys, name):
    assert run_inline(name, "--help").code == 0
    out = capsys.readouterr().out
    assert all(opt in out for opt in ("--model", "--backend", "--random-weights"))


@pytest.mark.parametrize("name, args, message", [
    ("folder_or_video", ("--video", "v.mp4", "--left-dir", "L", "--right-dir", "R", "--out", "o"),
     "give either --video or both"),
    ("folder_or_video", ("--left-dir", "L", "--out", "o"), "give either --video or both"),
    ("folder_or_video", ("--video", "v.mp4"), "give --out DIR and/or --out-video"),
    ("folder_or_video", ("--video", "v.mp4", "--out", "o", "--max-frames", 0), "--max-frames must be >= 1, got 0"),
    ("depth_and_pointcloud", ("--fx", 0, "--baseline", 0.1), "--fx and --baseline must be > 0"),
])
def test_bad_arguments_exit_2_before_loading_a_model(capsys, name, args, message):
    assert run_inline(name, *args).code == 2
    assert message in capsys.readouterr().err


def test_one_video_of_pairs_with_different_sizes_is_refused(tmp_path):
    for side, name in (("L", "left.png"), ("R", "right.png")):
        save_image(tmp_path / side / "a.png", crop(name))
        save_image(tmp_path / side / "b.png", crop(name)[:, :96])
    proc = run(tmp_path, "folder_or_video", "--left-dir", "L", "--right-dir", "R", "--out-video", "v.mp4", *RANDOM)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1] == ("error: pair b: frame 1 is 96x64 but the video is 128x64; "
                                                    "one video holds one frame size")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["L", "R"]        # no video, no temporary
