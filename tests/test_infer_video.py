"""`litematch infer --video / --camera` and `litematch_sdk.video`, on short videos written here.

The scene is a procedural stereo pair panned 4 px a frame (6 frames of 64x128); the model is the
suite's tiny random-init LiteMatch saved as a checkpoint, so the CLI and the test load the same weights.
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner, Result

from helpers import tiny_model
from litematch_sdk import StereoMatcher, video
from litematch_sdk.cli import main
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.io import read_disparity
from litematch_sdk.weights import save_checkpoint

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
FRAMES, H, W, STEP = 6, 64, 128, 4


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", tiny_model("base"), half=False)


@pytest.fixture(autouse=True)
def home(isolated_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Work in an empty tmp_path, with an empty manifest and cache (`isolated_home`) and one torch thread."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def scene() -> list[tuple[np.ndarray, np.ndarray]]:
    """A moving scene: one wide procedural pair, a window panned STEP px per frame (RGB uint8)."""
    s = render_pair(7, H, W + STEP * FRAMES, max_disp=24.0)
    return [(s.left[:, k * STEP:k * STEP + W], s.right[:, k * STEP:k * STEP + W]) for k in range(FRAMES)]


def write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> Path:
    writer = cv2.VideoWriter(str(path), video.video_codec(path), fps, frames[0].shape[1::-1])
    for f in frames:
        writer.write(np.ascontiguousarray(f[:, :, ::-1]))
    writer.release()
    return path


def read_video(path: Path) -> list[np.ndarray]:
    """Every frame, RGB."""
    cap, frames = cv2.VideoCapture(str(path)), []
    while True:
        ok, f = cap.read()
        if not ok:
            return frames
        frames.append(f[:, :, ::-1])


def infer(*args: str) -> Result:
    return cli("infer", *args)


def cli(*args: str) -> Result:
    return CliRunner().invoke(main, list(args))


def patch_predict(monkeypatch: pytest.MonkeyPatch, before: Callable[[int], object]) -> list[int]:
    """Make `StereoMatcher.predict` call ``before(n)`` before its n-th prediction; returns the call log."""
    real, calls = StereoMatcher.predict, []

    def predict(self: StereoMatcher, *a: object, **kw: object) -> object:
        calls.append(len(calls) + 1)
        before(len(calls))
        return real(self, *a, **kw)

    monkeypatch.setattr(StereoMatcher, "predict", predict)
    return calls


def fail(message: str) -> None:
    raise ValueError(message)


def clip_range(results: list) -> tuple[float, float]:
    """The range the clip must use: percentiles 1 and 99 of the first 5 frames' valid disparities."""
    lo, hi = np.percentile(np.concatenate([r.disparity[r.valid] for r in results[:5]]), [1, 99])
    return float(lo), float(hi)


def test_two_videos_frame_k_is_predict_on_frame_k(ckpt: Path, home: Path) -> None:
    pairs = scene()
    write_video(home / "l.mkv", [l for l, _ in pairs])
    write_video(home / "r.mkv", [r for _, r in pairs])
    res = cli("video", "l.mkv", "r.mkv", "-o", "out.mkv", "--raw-dir", "raw", "--model", str(ckpt),
                "--backend", "torch")
    assert res.exit_code == 0, res.output
    assert f"wrote {FRAMES} frames to out.mkv" in res.stdout and "frames/s" in res.stdout
    assert f"frame {FRAMES}/{FRAMES}" in res.stderr and "frames/s" in res.stderr
    out = read_video(home / "out.mkv")
    assert len(out) == FRAMES and out[0].shape == (H, W, 3)
    matcher = StereoMatcher(ckpt, backend="torch")
    results = [matcher.predict(l, r) for l, r in zip(read_video(home / "l.mkv"), read_video(home / "r.mkv"))]
    lo, hi = clip_range(results)
    for k, result in enumerate(results):
        disp, valid = read_disparity(home / "raw" / f"frame_{k:06d}.npy")
        np.testing.assert_array_equal(valid, result.valid)
        np.testing.assert_array_equal(disp[valid], result.disparity[valid])
        np.testing.assert_array_equal(out[k], result.colorize(vmin=lo, vmax=hi))    # .mkv is lossless
    assert sorted(p.name for p in home.iterdir() if p.name.startswith(".")) == []     # no temporary left


def test_side_by_side_every_second_frame_with_panel(ckpt: Path, home: Path) -> None:
    pairs = scene()
    write_video(home / "sbs.mp4", [np.concatenate([l, r], axis=1) for l, r in pairs])
    res = cli("video", "sbs.mp4", "--sbs", "-o", "out.mp4", "--every", "2", "--raw-dir", "raw", "--panel",
                "--model", str(ckpt), "--backend", "torch")
    assert res.exit_code == 0, res.output
    cap = cv2.VideoCapture("out.mp4")
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)
    out = read_video(home / "out.mp4")
    assert len(out) == 3 and out[0].shape[0] > H and out[0].shape[1] > 3 * W          # the panel's layout
    assert sorted(p.name for p in (home / "raw").iterdir()) == ["frame_000000.npy", "frame_000002.npy",
                                                                 "frame_000004.npy"]
    matcher = StereoMatcher(ckpt, backend="torch")
    decoded = read_video(home / "sbs.mp4")
    for k in (0, 2, 4):
        d, valid = read_disparity(home / "raw" / f"frame_{k:06d}.npy")
        want = matcher.predict(decoded[k][:, :W], decoded[k][:, W:])
        np.testing.assert_array_equal(d[valid], want.disparity[want.valid])


@pytest.fixture
def python_sigint() -> Iterator[None]:
    """Python's own Ctrl-C handler, as in a terminal: a process started in the background (`cmd &`,
    some CI runners) inherits SIGINT ignored, and no Ctrl-C could reach it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_finishes_the_frame_and_closes_the_video(ckpt: Path, home: Path, monkeypatch: pytest.MonkeyPatch,
                                                         python_sigint: None) -> None:
    pairs = scene()
    write_video(home / "l.mkv", [l for l, _ in pairs])
    write_video(home / "r.mkv", [r for _, r in pairs])
    calls = patch_predict(monkeypatch, lambda n: n == 3 and signal.raise_signal(signal.SIGINT))  # during frame 2
    res = cli("video", "l.mkv", "r.mkv", "-o", "out.mkv", "--raw-dir", "raw", "--model", str(ckpt),
                "--backend", "torch")
    assert res.exit_code == 130, res.output
    assert "stopped by Ctrl-C after 3 frames" in res.stderr and "wrote 3 frames to out.mkv" in res.stdout
    assert len(calls) == 3 and len(read_video(home / "out.mkv")) == 3
    assert len(list((home / "raw").iterdir())) == 3
    assert [p.name for p in home.iterdir() if p.name.startswith(".")] == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler     # the handler is put back


def test_an_error_mid_clip_leaves_no_output(ckpt: Path, home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pairs = scene()
    write_video(home / "l.mkv", [l for l, _ in pairs])
    write_video(home / "r.mkv", [r for _, r in pairs])
    patch_predict(monkeypatch, lambda n: n == 4 and fail("frame exploded"))
    res = cli("video", "l.mkv", "r.mkv", "-o", "out.mkv", "--model", str(ckpt), "--backend", "torch")
    assert res.exit_code == 1 and "frame exploded" in res.stderr
    assert sorted(p.name for p in home.iterdir()) == ["l.mkv", "r.mkv"]


def test_cameras_are_grabbed_together_and_drop_stale_frames(ckpt: Path, home: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    pairs = scene()
    files = {0: write_video(home / "cam0.mkv", [l for l, _ in pairs]),
             1: write_video(home / "cam1.mkv", [r for _, r in pairs])}
    real = cv2.VideoCapture
    monkeypatch.setattr(cv2, "VideoCapture", lambda spec: real(str(files[spec]) if isinstance(spec, int) else spec))
    res = cli("camera", "0", "1", "-o", "live.mkv", "--raw-dir", "raw", "--model", str(ckpt),
                "--backend", "torch")
    assert res.exit_code == 0, res.output
    indices = sorted(int(p.stem.split("_")[1]) for p in (home / "raw").iterdir())
    assert 1 <= len(indices) <= FRAMES and set(indices) <= set(range(FRAMES))
    assert len(read_video(home / "live.mkv")) == len(indices)
    matcher = StereoMatcher(ckpt, backend="torch")
    for k in indices:
        d, valid = read_disparity(home / "raw" / f"frame_{k:06d}.npy")
        want = matcher.predict(*pairs[k])                   # lossless: the decoded frame is the written one
        np.testing.assert_array_equal(d[valid], want.disparity[want.valid])
    files[2] = write_video(home / "cam2.mkv", [np.concatenate(p, axis=1) for p in pairs])     # one SBS camera
    res = cli("camera", "2", "--sbs", "-o", "sbs.mkv", "--raw-dir", "raw2", "--model", str(ckpt),
                "--backend", "torch")
    assert res.exit_code == 0, res.output
    k = min(int(p.stem.split("_")[1]) for p in (home / "raw2").iterdir())
    d, valid = read_disparity(home / "raw2" / f"frame_{k:06d}.npy")
    want = matcher.predict(*pairs[k])
    np.testing.assert_array_equal(d[valid], want.disparity[want.valid])


def test_decoding_runs_on_its_own_thread(home: Path) -> None:
    pairs = scene()
    write_video(home / "l.mkv", [l for l, _ in pairs])
    write_video(home / "r.mkv", [r for _, r in pairs])
    source = video.open_videos(home / "l.mkv", home / "r.mkv")
    threads, decode = [], source.decode
    source.decode = lambda i: (threads.append(threading.current_thread().name), decode(i))[1]
    frames = list(video.Prefetcher(source, every=2))
    source.close()
    assert [f.index for f in frames] == [0, 2, 4] and set(threads) == {"litematch-decode"}
    np.testing.assert_array_equal(frames[1].left[:, :, ::-1], pairs[2][0])


@pytest.mark.parametrize("args, code, message", [
    (["video", "nope.mp4", "r.mkv", "-o", "o.mp4"], 1, "cannot open the left video nope.mp4: file not found"),
    (["video", "l.mkv", "r.mkv", "-o", "o.gif"], 1, "unknown extension '.gif'; use one of .mp4, .avi, .mkv"),
    (["video", "l.mkv", "r.mkv", "-o", "l.mkv"], 1, "-o l.mkv is an input video"),
    (["video", "l.mkv", "-o", "o.mkv"], 2, "`litematch video` takes LEFT RIGHT, or one side-by-side source with --sbs"),
    (["video", "l.mkv", "r.mkv", "--sbs", "-o", "o.mkv"], 2, "one side-by-side source with --sbs"),
    (["camera", "a", "b", "-o", "o.mkv"], 2, "`litematch camera` takes OpenCV capture indices"),
    (["camera", "7", "8", "-o", "o.mkv"], 1, "cannot open camera 7"),
    (["infer", "--video", "l.mkv", "-o", "o.mkv"], 2, "`litematch video` takes LEFT RIGHT"),       # the old flag
    (["infer", "l.png", "r.png", "-o", "o.png", "--every", "2"], 2,
     "--sbs, --every and --raw-dir belong to `litematch video` and `litematch camera`"),
    (["infer", "--video", "l.mkv", "r.mkv", "-o", "o.mkv", "--depth", "d.png"], 2,
     "--calib, --depth, --ply and the filters apply to image pairs"),
])
def test_video_errors(home: Path, args: list[str], code: int, message: str) -> None:
    write_video(home / "l.mkv", [np.zeros((H, W, 3), np.uint8)] * 2)
    write_video(home / "r.mkv", [np.zeros((H, W, 3), np.uint8)] * 2)
    res = cli(*args, "--random-weights")
    assert res.exit_code == code and message in res.output, res.output
    assert "Traceback" not in res.output and not list(home.glob("o.*")) and not list(home.glob(".*tmp*"))


def test_sink_is_atomic(home: Path) -> None:
    frame = np.zeros((32, 48, 3), np.uint8)
    with pytest.raises(RuntimeError):
        with video.VideoSink(home / "a.mkv", fps=5) as sink:
            sink.write(frame)
            raise RuntimeError("stop")
    assert list(home.glob("*.mkv")) == [] and list(home.glob(".*")) == []
    with video.VideoSink(home / "b.mkv", fps=5) as sink:
        sink.write(frame)
        with pytest.raises(video.VideoError, match="frame 1 is 48x31 but the video is 48x32"):
            sink.write(frame[:31])
        sink.write(frame)
    assert len(read_video(home / "b.mkv")) == 2


def test_warnings_are_cli_lines(home: Path) -> None:
    pairs = scene()
    write_video(home / "l.mkv", [l for l, _ in pairs])
    write_video(home / "r.mkv", [r for _, r in pairs])
    res = cli("video", "l.mkv", "r.mkv", "-o", "o.mkv", "--every", "3", "--scale", "0.5", "--random-weights",
                "--backend", "torch")
    assert res.exit_code == 0, res.output
    assert "warning: LiteMatch is running with UNTRAINED random weights" in res.stderr
    assert "matcher.predict(" not in res.stderr                # no Python warning source lines
    assert len(read_video(home / "o.mkv")) == 2


def test_the_old_infer_flags_still_run_the_video_command_with_a_deprecation(home: Path, ckpt: Path) -> None:
    """``litematch infer --video`` (and --sbs, --every, --raw-dir) writes what ``litematch video`` writes,
    and says to use it; the new command says nothing of the kind."""
    pairs = scene()
    write_video(home / "l.mkv", [l for l, _ in pairs])
    write_video(home / "r.mkv", [r for _, r in pairs])
    common = ["-o", "{}.mkv", "--every", "2", "--raw-dir", "{}", "--model", str(ckpt), "--backend", "torch"]
    new = cli("video", "l.mkv", "r.mkv", *[a.format("new") for a in common])
    old = infer("--video", "l.mkv", "r.mkv", *[a.format("old") for a in common])
    assert new.exit_code == 0 and old.exit_code == 0, (new.output, old.output)
    assert "deprecated" in old.stderr and "litematch video LEFT RIGHT -o OUT" in old.stderr
    assert "deprecated" not in new.stderr
    new_raw, old_raw = sorted((home / "new").glob("*.npy")), sorted((home / "old").glob("*.npy"))
    assert [p.name for p in new_raw] == [p.name for p in old_raw] and len(new_raw) == FRAMES // 2
    for a, b in zip(new_raw, old_raw):
        np.testing.assert_array_equal(np.load(a), np.load(b))
