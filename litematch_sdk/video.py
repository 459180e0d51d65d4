"""Stereo video and cameras: frames decoded on a thread, predicted one by one, written as a video.

    source = open_videos("left.mp4", "right.mp4")       # or open_videos("sbs.mp4", sbs=True),
                                                        # open_cameras(0, 1), open_cameras(0, sbs=True)
    with VideoSink("out.mp4", fps=source.output_fps(every=1)) as sink:
        summary = run(matcher, source, sink, style=Style(colorbar=True))

A decoding thread keeps a few frames ready (`Prefetcher`), so the network never waits for the
disk or the camera; from a live camera it drops the oldest waiting frame rather than fall behind.
The clip gets one colour range, from the first `RANGE_FRAMES` frames (or the style's fixed
vmin/vmax), so the colours of all frames mean the same disparities. `stop_on_interrupt` turns
Ctrl-C into a request to stop after the current frame; the sink then closes a complete file,
written under a temporary name and renamed at the end (an interrupted or failed run never
leaves half a file under the output name).
"""
from __future__ import annotations

import contextlib
import math
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np

from .io import temp_path, write_disparity
from .runtime.matcher import StereoMatcher
from .runtime.options import PredictOptions
from .runtime.result import StereoResult
from .runtime.viz import ColorRange, Style, color_range

#: Output video containers and the codec each is written with (.mkv: FFV1, lossless).
VIDEO_CODECS = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "FFV1"}
#: The clip's colour range is taken from this many first frames.
RANGE_FRAMES = 5
#: Frames the decoding thread keeps ready.
QUEUE_FRAMES = 4
#: Output frame rate when the source does not report one (cameras often do not).
DEFAULT_FPS = 30.0


class VideoError(ValueError):
    """A video or camera that cannot be opened, read or written; the message says how to fix it."""


@dataclass(frozen=True)
class StereoFrame:
    """Frame `index` of the source (counting skipped frames): left and right, uint8 BGR as decoded."""

    index: int
    left: np.ndarray
    right: np.ndarray


class FrameSource:
    """Synchronised frames from two captures (left, right) or one side-by-side capture.

    With two captures every frame is grabbed on both before either is decoded, so the views
    of a camera pair are as close in time as OpenCV gets them.
    """

    def __init__(self, captures: list[cv2.VideoCapture], names: list[str], *, sbs: bool, live: bool):
        self.captures, self.names, self.sbs, self.live = captures, names, sbs, live
        fps = captures[0].get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else None
        counts = [int(c.get(cv2.CAP_PROP_FRAME_COUNT)) for c in captures]
        self.frame_count = None if live or min(counts) <= 0 else min(counts)

    def output_fps(self, every: int = 1) -> float:
        """The frame rate of an output that keeps every `every`-th frame."""
        return (self.fps or DEFAULT_FPS) / every

    def grab(self) -> bool:
        """Advance every capture by one frame without decoding it; False at the end."""
        return all([c.grab() for c in self.captures])

    def decode(self, index: int) -> StereoFrame:
        """The frame last grabbed."""
        images = []
        for cap, name in zip(self.captures, self.names):
            ok, img = cap.retrieve()
            if not ok or img is None:
                raise VideoError(f"{name}: frame {index} could not be decoded; the file is corrupt or the "
                                 "camera stopped")
            images.append(img)
        if self.sbs:
            half = images[0].shape[1] // 2
            return StereoFrame(index, images[0][:, :half], images[0][:, half:2 * half])
        left, right = images
        if left.shape != right.shape:
            raise VideoError(f"{self.names[0]} is {left.shape[1]}x{left.shape[0]} (WxH) but {self.names[1]} is "
                             f"{right.shape[1]}x{right.shape[0]}; the two views of a stereo video have one size")
        return StereoFrame(index, left, right)

    def close(self) -> None:
        for c in self.captures:
            c.release()


def _open(spec: str | int, what: str) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(spec) if isinstance(spec, int) else cv2.VideoCapture(str(spec))
    if not cap.isOpened():
        if isinstance(spec, int):
            raise VideoError(f"cannot open camera {spec}: no such device, or another program holds it; "
                             "check the index (0, 1, ...) and that the camera is connected")
        hint = "file not found" if not Path(spec).is_file() else "OpenCV cannot decode this format"
        raise VideoError(f"cannot open the {what} video {spec}: {hint}; give an .mp4/.avi/.mkv file")
    return cap


def open_videos(left: str | os.PathLike, right: str | os.PathLike | None = None, *, sbs: bool = False) -> FrameSource:
    """Two video files (left, right), or with `sbs` one side-by-side video (left | right halves;
    an odd last column is dropped)."""
    if sbs == (right is not None):
        raise VideoError("give a left and a right video, or one side-by-side video with sbs=True (--sbs)")
    names = [str(left)] if sbs else [str(left), str(right)]
    caps = [_open(n, w) for n, w in zip(names, ["side-by-side" if sbs else "left", "right"])]
    return FrameSource(caps, names, sbs=sbs, live=False)


def open_cameras(left: int, right: int | None = None, *, sbs: bool = False) -> FrameSource:
    """Two OpenCV capture indices (left, right), or with `sbs` one side-by-side stereo camera."""
    if sbs == (right is not None):
        raise VideoError("give two camera indices (left, right), or one side-by-side camera with sbs=True (--sbs)")
    indices = [left] if sbs else [left, right]
    caps = [_open(int(i), "camera") for i in indices]
    return FrameSource(caps, [f"camera {i}" for i in indices], sbs=sbs, live=True)


_END = object()


class Prefetcher:
    """Decodes every `every`-th frame of `source` on a thread into a queue of `size` frames.

    Iterating yields `StereoFrame`s in order; an error on the thread is raised in the consumer.
    A live source drops its oldest waiting frame when the queue is full; a file never drops.
    """

    def __init__(self, source: FrameSource, every: int = 1, size: int = QUEUE_FRAMES):
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.source, self.every = source, every
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=size)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="litematch-decode", daemon=True)
        self._thread.start()

    def _put(self, item: Any) -> None:
        while not self._stop.is_set():
            if self.source.live and item is not _END and self._queue.full():
                with contextlib.suppress(queue.Empty):
                    self._queue.get_nowait()          # a camera: the newest frame matters
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def _work(self) -> None:
        index = 0
        try:
            while not self._stop.is_set():
                if not self.source.grab():
                    break
                if index % self.every == 0:
                    self._put(self.source.decode(index))
                index += 1
            self._put(_END)
        except BaseException as e:            # handed to the consumer, raised there
            self._put(e)

    def __iter__(self) -> Iterator[StereoFrame]:
        while True:
            item = self._queue.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def close(self) -> None:
        """Stop the thread (it finishes the frame it is decoding)."""
        self._stop.set()
        self._thread.join(timeout=5)


def video_codec(path: str | os.PathLike) -> int:
    """The fourcc `VideoSink` writes `path` with, or a `VideoError` naming the extensions it knows."""
    p = Path(path)
    codec = VIDEO_CODECS.get(p.suffix.lower())
    if codec is None:
        raise VideoError(f"cannot write the video {p}: unknown extension {p.suffix or '(none)'!r}; use one of "
                         f"{', '.join(VIDEO_CODECS)} (.mkv is lossless)")
    return cv2.VideoWriter_fourcc(*codec)


class VideoSink:
    """Writes uint8 RGB frames to a video (codec by extension: `VIDEO_CODECS`) under a temporary
    name next to `path`, renamed to `path` by `close`; `abort` deletes it. As a context manager
    it closes on success and aborts on an error."""

    def __init__(self, path: str | os.PathLike, fps: float):
        self.path = Path(path)
        self.fourcc, self.fps = video_codec(self.path), float(fps)
        self.tmp = temp_path(self.path)
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        size = (rgb.shape[1], rgb.shape[0])
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = cv2.VideoWriter(str(self.tmp), self.fourcc, self.fps, size)
            if not self._writer.isOpened():
                raise VideoError(f"OpenCV cannot write a {self.path.suffix} video to {self.path}; check that the "
                                 "folder is writable, or try another extension: " + ", ".join(VIDEO_CODECS))
            self._size = size
        if size != self._size:
            raise VideoError(f"frame {self.frames} is {size[0]}x{size[1]} but the video is "
                             f"{self._size[0]}x{self._size[1]}; one video holds one frame size")
        self._writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))        # OpenCV writes BGR
        self.frames += 1

    def close(self) -> Path:
        """Finish the file and move it to `path`."""
        if self._writer is None:
            raise VideoError(f"no frame was written, so {self.path} was not created")
        self._writer.release()
        self._writer = None
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoSink:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is None and self.frames:
            self.close()
        else:
            self.abort()


@contextlib.contextmanager
def stop_on_interrupt() -> Iterator[threading.Event]:
    """An event that the first Ctrl-C sets (the loop then stops after its current frame); a
    second Ctrl-C interrupts at once. Outside the main thread it is a plain event."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


class Progress:
    """Counts frames and frames/s; with a `stream`, shows them on one status line (of the total when known)."""

    def __init__(self, total: int | None, stream: TextIO | None, interval: float = 0.5):
        self.total, self.stream, self.interval = total, stream, interval
        self.done, self.start, self._shown = 0, time.perf_counter(), 0.0

    def rate(self) -> float:
        elapsed = time.perf_counter() - self.start
        return self.done / elapsed if elapsed > 0 else 0.0

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self._shown >= self.interval:
            self._shown = now
            self._print()

    def _print(self) -> None:
        if self.stream is None:
            return
        of = f"/{self.total}" if self.total is not None else ""
        print(f"\rframe {self.done}{of}  {self.rate():.2f} frames/s", end="", file=self.stream, flush=True)

    def finish(self) -> None:
        if self.stream is not None:
            self._print()
            print(file=self.stream, flush=True)


@dataclass(frozen=True)
class VideoSummary:
    """What `run` did: frames written, whether Ctrl-C (or `stop`) ended it, the clip's colour
    range (as in a result's ``metadata["color_range"]``) and the mean frames/s."""

    frames: int
    interrupted: bool
    color_range: dict[str, Any] | None
    frames_per_second: float


def clip_style(style: Style, results: list[StereoResult]) -> Style:
    """`style` with vmin/vmax fixed for the whole clip: the style's own, else robust percentiles
    of the valid disparities of `results` (the first frames) pooled."""
    if style.vmin is not None and style.vmax is not None:
        return style
    values = np.concatenate([r.disparity[r.valid] for r in results]) if results else np.zeros(0, np.float32)
    rng = color_range(values, vmin=style.vmin, vmax=style.vmax, cmap=style.cmap)
    return replace(style, vmin=rng.vmin, vmax=rng.vmax)


def run(matcher: StereoMatcher, source: FrameSource, sink: VideoSink | None, *,
        options: PredictOptions = PredictOptions(), style: Style | None = None, every: int = 1,
        raw_dir: str | os.PathLike | None = None, progress: bool = True, stop: threading.Event | None = None,
        on_frame: Callable[[StereoFrame, StereoResult], None] | None = None) -> VideoSummary:
    """Predict every `every`-th frame of `source` and write its picture (`StereoResult.render`
    with one colour range for the clip, see `clip_style`) to `sink`, and with `raw_dir` its raw
    disparity as ``frame_<index>.npy`` (the source's frame index). `options` go to
    `StereoMatcher.predict` (the frames are BGR); `style`, when given, replaces ``options.style``.
    Stops at the end of the source or after the frame during which `stop` was set. The caller closes
    `sink` (a `VideoSink` context does).
    """
    options = options.but(bgr=True, **({} if style is None else {"style": style}))
    style = options.style
    raw = None if raw_dir is None else Path(raw_dir)
    bar = Progress(None if source.frame_count is None else -(-source.frame_count // every),
                   sys.stderr if progress else None)
    frames = Prefetcher(source, every)
    pending: list[tuple[StereoFrame, StereoResult]] = []
    fixed: Style | None = None
    written = 0

    def flush() -> None:
        nonlocal written
        for frame, result in pending:
            if sink is not None:
                sink.write(result.render(fixed, left=frame.left[:, :, ::-1]))
            written += 1
        pending.clear()

    try:
        for frame in frames:
            result = matcher.predict(frame.left, frame.right, options)
            if raw is not None:
                write_disparity(raw / f"frame_{frame.index:06d}.npy", result.disparity, result.valid)
            if on_frame is not None:
                on_frame(frame, result)
            pending.append((frame, result))
            if fixed is None and len(pending) >= RANGE_FRAMES:
                fixed = clip_style(style, [r for _, r in pending])
            if fixed is not None:
                flush()
            bar.update()
            if stop is not None and stop.is_set():
                break
        if pending:
            fixed = fixed or clip_style(style, [r for _, r in pending])
            flush()
    finally:
        frames.close()
        bar.finish()
    rng = None if fixed is None else ColorRange(fixed.vmin, fixed.vmax, fixed.cmap).as_dict()
    return VideoSummary(written, bool(stop is not None and stop.is_set()), rng, bar.rate())
