"""`litematch infer --calib/--depth/--ply/filters` and `litematch rectify` (random-init model, tiny images)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner, Result

from litematch_sdk.camera import StereoRig, write_opencv
from litematch_sdk.cli import main
from litematch_sdk.io import read_disparity

pytestmark = pytest.mark.usefixtures("isolated_home")
H, W = 64, 96
#: Middlebury-style rectified calibration: f = 80 px, baseline 250 mm, doffs 2 px.
CALIB_TXT = (f"cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\ndoffs=2\nbaseline=250\n"
             f"width={W}\nheight={H}\nndisp=64\n")


@pytest.fixture
def work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    cv2.imwrite("l.png", img)
    cv2.imwrite("r.png", np.roll(img, -4, axis=1))
    Path("calib.txt").write_text(CALIB_TXT)
    return tmp_path


def run(*args: str) -> Result:
    return CliRunner().invoke(main, list(args))


def test_infer_writes_metric_depth_png_npy_and_a_ply_from_the_calibration(work: Path) -> None:
    base = ["infer", "l.png", "r.png", "--calib", "calib.txt", "--random-weights", "--lr-check", "--min-confidence",
            "0.01", "--max-depth", "20000"]
    res = run(*base, "-o", "disp.png", "--raw", "disp.pfm", "--depth", "depth.png", "--ply", "cloud.ply")
    assert res.exit_code == 0, res.output
    assert {"wrote depth.png", "wrote cloud.ply", "wrote disp.pfm"} <= set(res.stdout.splitlines())
    disp, valid = read_disparity("disp.pfm")
    mm = cv2.imread("depth.png", cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16 and mm.shape == (H, W)
    want = 80 * 250 / (disp + 2)                                     # f B / (d + doffs), already in mm
    keep = valid & (want <= 20000)
    np.testing.assert_array_equal(mm > 0, keep)
    np.testing.assert_allclose(mm[keep], np.rint(want[keep]), atol=1)
    head = Path("cloud.ply").read_bytes()[:300].decode("ascii", "replace")
    assert f"element vertex {int(keep.sum())}\n" in head
    res = run(*base, "-o", "disp2.png", "--raw", "disp2.npy", "--depth", "depth.npy")   # another random model
    assert res.exit_code == 0, res.output
    disp, valid = read_disparity("disp2.npy")
    want = 80 * 250 / (disp + 2)
    keep = valid & (want <= 20000)
    depth = np.load("depth.npy")
    assert depth.dtype == np.float32
    np.testing.assert_array_equal(np.isfinite(depth), keep)
    np.testing.assert_allclose(depth[keep], want[keep], rtol=1e-5)


def test_infer_batch_names_depth_and_ply_after_each_pair(work: Path) -> None:
    for side, name in (("L", "l.png"), ("R", "r.png")):
        Path(side).mkdir()
        for stem in ("a", "b"):
            Path(side, f"{stem}.png").write_bytes(Path(name).read_bytes())
    res = run("infer", "--left-dir", "L", "--right-dir", "R", "-o", "out", "--calib", "calib.txt",
              "--depth", ".npy", "--ply", "ply", "--random-weights")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in Path("out").iterdir()) == ["a.ply", "a.png", "a_depth.npy", "b.ply", "b.png",
                                                              "b_depth.npy"]


def _ply_points(path: str) -> np.ndarray:
    from litematch_sdk.geometry.pointcloud import VERTEX_DTYPE

    head, body = Path(path).read_bytes().split(b"end_header\n", 1)
    assert b"format binary_little_endian 1.0" in head
    v = np.frombuffer(body, dtype=VERTEX_DTYPE)
    assert f"element vertex {len(v)}".encode() in head
    return np.stack([v["x"], v["y"], v["z"]], axis=1)


@pytest.mark.parametrize("principal", [("--cx", "40", "--cy", "30"), ()])
def test_fx_and_baseline_give_depth_and_a_ply_without_calib(work: Path, principal: tuple[str, ...]) -> None:
    """An already rectified pair, fx + baseline (+ cx, cy, doffs): depth = fx B / (d + doffs),
    a metric PLY read back, and the panel's depth tile."""
    res = run("infer", "l.png", "r.png", "--random-weights", "-o", "panel.png", "--panel", "--raw", "disp.pfm",
              "--fx", "80", "--baseline", "0.25", "--doffs", "2", *principal, "--depth", "depth.npy",
              "--ply", "cloud.ply")
    assert res.exit_code == 0, res.output
    disp, valid = read_disparity("disp.pfm")
    depth = np.load("depth.npy")
    want = 80 * 0.25 / (disp + 2)
    np.testing.assert_array_equal(np.isfinite(depth), valid)
    np.testing.assert_allclose(depth[valid], want[valid], rtol=1e-5)
    cx, cy = (40.0, 30.0) if principal else ((W - 1) / 2, (H - 1) / 2)
    ys, xs = np.nonzero(valid)
    z = want[valid]
    np.testing.assert_allclose(_ply_points("cloud.ply"), np.stack([(xs - cx) * z / 80, (ys - cy) * z / 80, z], 1),
                               rtol=1e-4, atol=1e-5)
    panel = cv2.imread("panel.png")
    assert panel.shape[0] > 2 * H                                 # two rows: the depth tile is there


@pytest.mark.parametrize("args, code, message", [
    (["--fx", "80", "--depth", "d.png"], 2, "give --fx and --baseline together"),
    (["--baseline", "0.2", "--ply", "c.ply"], 2, "give --fx and --baseline together"),
    (["--cx", "40", "--cy", "30"], 2, "--cx, --cy need --calib, or --fx and --baseline"),
    (["--fx", "80", "--baseline", "0.2", "--cx", "40", "--ply", "c.ply"], 2, "give --cx and --cy together"),
    (["--calib", "calib.txt", "--doffs", "2"], 2, "drop --doffs"),
    (["--fx", "80", "--baseline", "0.2", "--depth", "d.tiff"], 1, "--depth must end in one of"),
    (["--depth", "d.png"], 2, "--depth need --calib"),
    (["--calib", "missing.yaml"], 1, "calibration file not found: missing.yaml"),
    (["--calib", "calib.txt", "--depth", "d.tiff"], 1, "--depth must end in one of .npy, .pfm, .png"),
    (["--calib", "calib.txt", "--ply", "l.png"], 1, "--ply must end in one of .ply"),
    (["--calib", "bad.txt"], 1, "bad.txt: this Middlebury/ETH3D calibration has no 'baseline'"),
    (["--calib", "small.txt", "--depth", "d.png"], 1,
     "the images are 96x64 (WxH) but the calibration small.txt is for 48x32"),
    (["--lr-check", "0"], 2, "--lr-check"),
    (["--calib-unit", "mm"], 2, "--calib-unit need --calib"),
])
def test_infer_camera_option_errors(work: Path, args: list[str], code: int, message: str) -> None:
    Path("bad.txt").write_text("cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\n")
    Path("small.txt").write_text(CALIB_TXT.replace(f"width={W}", "width=48").replace(f"height={H}", "height=32"))
    res = run("infer", "l.png", "r.png", "-o", "disp.png", "--random-weights", *args)
    assert res.exit_code == code, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not Path("disp.png").exists() and not Path("d.png").exists()


def test_rectify_writes_the_pair_the_overlay_and_the_rectification(work: Path) -> None:
    k = np.array([[90.0, 0, 47.0], [0, 90.0, 32.0], [0, 0, 1]])
    rig = StereoRig(k, [-0.05, 0.01, 0, 0, 0], k, [-0.04, 0, 0, 0, 0], cv2.Rodrigues(np.array([0.0, 0.02, 0.01]))[0],
                    [-0.1, 0.0, 0.001], size=(W, H))
    write_opencv("rig.yaml", rig)
    res = run("rectify", "l.png", "r.png", "--calib", "rig.yaml", "-o", "rect", "--step", "16")
    assert res.exit_code == 0, res.output
    g = rig.rectification()
    assert f"focal {g.focal:.3f} px, baseline {g.baseline:.6g} m, doffs 0.000 px" in res.stdout
    want_l, _ = rig.rectify(cv2.cvtColor(cv2.imread("l.png"), cv2.COLOR_BGR2RGB).astype(np.float32),
                                 cv2.cvtColor(cv2.imread("r.png"), cv2.COLOR_BGR2RGB).astype(np.float32))
    got_l = cv2.cvtColor(cv2.imread("rect/left.png"), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(got_l, np.clip(np.rint(want_l), 0, 255).astype(np.uint8))
    overlay = cv2.cvtColor(cv2.imread("rect/epipolar.png"), cv2.COLOR_BGR2RGB)
    assert overlay.shape == (H, 2 * W, 3)
    np.testing.assert_array_equal(overlay[8], np.tile([255, 0, 0], (2 * W, 1)))      # first line at step // 2
    np.testing.assert_array_equal(overlay[9, :W], got_l[9])
    back = StereoRig.from_file("rect/rectified.yaml")
    np.testing.assert_allclose(back.rectification().Q, g.Q, rtol=1e-12)
    res = run("rectify", "l.png", "r.png", "--calib", "rig.yaml", "-o", "rect_mm", "--calib-unit", "mm")
    assert res.exit_code == 0 and f"baseline {g.baseline:.6g} mm" in res.stdout, res.output
    assert StereoRig.from_file("rect_mm/rectified.yaml").unit == "mm"


def test_rectify_never_overwrites_its_inputs(work: Path) -> None:
    """-o the folder of raw frames named left.png / right.png, or a calibration named rectified.yaml."""
    Path("raw").mkdir()
    for name in ("left.png", "right.png"):
        Path("raw", name).write_bytes(Path("l.png" if name == "left.png" else "r.png").read_bytes())
    Path("rectified.yaml").symlink_to("calib.txt")               # a link to the calibration, in the -o folder
    before = {p: p.read_bytes() for p in (Path("raw/left.png"), Path("raw/right.png"), Path("calib.txt"))}
    res = run("rectify", "raw/left.png", "raw/right.png", "--calib", "calib.txt", "-o", "raw")
    assert res.exit_code == 1 and "would overwrite its input raw/left.png" in res.output, res.output
    res = run("rectify", "l.png", "r.png", "--calib", "calib.txt", "-o", ".")
    assert res.exit_code == 1 and "would overwrite its input calib.txt" in res.output, res.output
    assert {p: p.read_bytes() for p in before} == before and not Path("left.png").exists()


def test_camera_rig_example_goes_from_raw_frames_and_yaml_to_a_cloud(work: Path) -> None:
    example = Path(__file__).resolve().parent.parent / "examples" / "camera_rig.py"
    out = subprocess.run([sys.executable, str(example), "--demo", "demo", "--random-weights", "--backend", "torch",
                          "--depth-out", "demo/depth.npy", "--max-depth", "5", "-o", "demo/cloud.ply"],
                         capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in Path("demo").iterdir()) == ["cloud.ply", "depth.npy", "left.png", "right.png",
                                                              "stereo.yaml"]
    rig = StereoRig.from_file("demo/stereo.yaml")
    assert rig.size == (320, 240) and not rig.rectified and rig.D1[0] == -0.12
    depth = np.load("demo/depth.npy")
    points = int(np.isfinite(depth).sum())
    assert f"wrote demo/cloud.ply: {points} points" in out.stdout
    assert f"element vertex {points}\n" in Path("demo/cloud.ply").read_bytes()[:300].decode("ascii", "replace")
    assert np.nanmax(depth) <= 5
