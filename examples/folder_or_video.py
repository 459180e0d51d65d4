"""Coloured disparities for a folder of pairs or a side-by-side stereo video.

    python examples/folder_or_video.py --left-dir L --right-dir R --out OUT      # pairs share a file name
    python examples/folder_or_video.py --video sbs.mp4 --out OUT --max-frames 100
    python examples/folder_or_video.py --video sbs.mp4 --out-video disp.mp4        # mp4v, the input's fps

Each video frame is split in the middle into left | right halves (an odd last column is
dropped); frames are decoded on a thread (`litematch_sdk.video`). --out writes OUT/<name>.png per
pair (frames: frame_000000.png, ...); --out-video writes one video (10 fps for folders). Both may
be given. `litematch video` (and `litematch camera`) does the video case with colour bars, cameras and Ctrl-C.
"""
from __future__ import annotations

import argparse
import contextlib
import itertools
import sys
from collections.abc import Iterator
from pathlib import Path

from litematch_sdk import StereoMatcher, StereoResult
from litematch_sdk import video as stereo_video
from litematch_sdk.io import save_image
from litematch_sdk.runtime.matcher import BACKENDS

Named = Iterator[tuple[str, StereoResult]]
DEFAULT_FPS = 10.0


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left-dir", type=Path)
    p.add_argument("--right-dir", type=Path)
    p.add_argument("--video", type=Path, help="side-by-side stereo video (left | right)")
    p.add_argument("--out", type=Path, help="directory for one coloured PNG per pair or frame")
    p.add_argument("--out-video", type=Path, help="write the coloured disparities as an mp4v video")
    p.add_argument("--max-frames", type=int, help="stop after N pairs or frames")
    p.add_argument("--model", default="base", help="manifest name, .pt checkpoint or .onnx graph")
    p.add_argument("--backend", choices=BACKENDS, default="auto")
    p.add_argument("--random-weights", action="store_true", help="untrained model (for tests and demos)")
    args = p.parse_args()
    if (args.video is None) == (args.left_dir is None or args.right_dir is None):
        p.error("give either --video or both --left-dir and --right-dir")
    if args.out is None and args.out_video is None:
        p.error("give --out DIR and/or --out-video FILE.mp4")
    if args.max_frames is not None and args.max_frames < 1:
        p.error(f"--max-frames must be >= 1, got {args.max_frames}")
    return args


def folder(matcher: StereoMatcher, left_dir: Path, right_dir: Path, limit: int | None) -> Named:
    """Predictions for the files present under the same name in both directories (a progress bar on stderr)."""
    names = sorted({p.name for p in left_dir.glob("*") if p.is_file()} & {p.name for p in right_dir.glob("*")})
    if not names:
        raise ValueError(f"no file name appears in both {left_dir} and {right_dir}; name each pair's images alike")
    names = names[:limit]
    results = matcher.predict_batch([(left_dir / n, right_dir / n) for n in names], progress=True)
    return zip((Path(n).stem for n in names), results)


def video(matcher: StereoMatcher, source: stereo_video.FrameSource, limit: int | None) -> Named:
    """Predictions for a side-by-side video's frames, decoded ahead on a thread (a frame counter on stderr)."""
    frames = stereo_video.Prefetcher(source)
    try:
        for frame in itertools.islice(frames, limit):
            print(f"\rframe {frame.index + 1}", end="", file=sys.stderr, flush=True)
            yield f"frame_{frame.index:06d}", matcher.predict(frame.left, frame.right, bgr=True)
    finally:
        frames.close()
        source.close()
        print(file=sys.stderr)


def write(results: Named, out: Path | None, out_video: Path | None, fps: float) -> int:
    """Save each coloured disparity as OUT/<name>.png and/or a frame of `out_video`; returns the count."""
    n = 0
    with stereo_video.VideoSink(out_video, fps) if out_video else contextlib.nullcontext() as sink:
        for n, (name, result) in enumerate(results, 1):
            rgb = result.colorize()
            if out is not None:
                save_image(out / f"{name}.png", rgb)
            if sink is not None:
                try:
                    sink.write(rgb)
                except stereo_video.VideoError as e:
                    raise ValueError(f"pair {name}: {e}") from None
    if n == 0:
        raise ValueError("no frame could be read from the video; check that it is not empty or corrupt")
    return n


def main() -> None:
    args = parse_args()
    matcher = StereoMatcher(args.model, backend=args.backend, random_init=args.random_weights)
    if args.video is not None:
        source = stereo_video.open_videos(args.video, sbs=True)
        fps, results = source.output_fps(), video(matcher, source, args.max_frames)
    else:
        fps, results = DEFAULT_FPS, folder(matcher, args.left_dir, args.right_dir, args.max_frames)
    n = write(results, args.out, args.out_video, fps)
    print(f"wrote {n} coloured disparities to {' and '.join(str(p) for p in (args.out, args.out_video) if p)}")


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as e:        # the SDK's input and weights errors: one line, exit code 1
        sys.exit(f"error: {e}")
