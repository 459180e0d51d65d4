"""`litematch video` and `litematch camera`: the command-line side of `litematch_sdk.video`.

    litematch video left.mp4 right.mp4 -o out.mp4 [--every N] [--raw-dir DIR]
    litematch video sbs.mp4 --sbs -o out.mkv                # one side-by-side video (.mkv: lossless)
    litematch camera 0 1 -o live.mp4                        # two OpenCV cameras; Ctrl-C stops cleanly

Both take the model, size and picture options of `litematch infer` (`option_groups`). The old
spellings ``litematch infer --video`` / ``--camera`` still run here, with a deprecation message.

Exit codes: 0 when the source ended, 130 when Ctrl-C stopped it (the video is complete up to
the last frame), 1 on an error (nothing is left under the output name).
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from ..runtime.matcher import MatcherSpec
from ..runtime.options import PredictOptions
from ..runtime.viz import Style
from .common import USER_ERRORS, messages_to_stderr
from .option_groups import matcher_options, picture_options, sizing_options

#: Exit code of a run that Ctrl-C stopped (128 + SIGINT), after a clean close of the video.
INTERRUPTED_EXIT = 130


def _camera_index(value: Path | None, what: str) -> int | None:
    if value is None:
        return None
    try:
        return int(str(value))
    except ValueError:
        raise click.UsageError(f"`litematch camera` takes OpenCV capture indices such as 0 1; {what} is "
                               f"{str(value)!r}") from None


def _check_paths(sources: list[Path], output: Path, raw_dir: Path | None) -> None:
    resolved = {p.resolve() for p in sources}
    if output.resolve() in resolved:
        raise click.ClickException(f"-o {output} is an input video; write the result to another file")
    if raw_dir is not None and raw_dir.exists() and not raw_dir.is_dir():
        raise click.ClickException(f"--raw-dir {raw_dir} is a file, not a directory; give a directory")


def run_video(left: Path | None, right: Path | None, output: Path, *, camera: bool, sbs: bool, every: int,
              raw_dir: Path | None, options: PredictOptions, matcher: MatcherSpec,
              user_errors: tuple[type[Exception], ...]) -> None:
    """Open the source, run `litematch_sdk.video.run` into `output`, report and set the exit code."""
    from .. import video

    kind = "camera" if camera else "video"
    if left is None or (right is None) != sbs:
        raise click.UsageError(f"`litematch {kind}` takes LEFT RIGHT, or one side-by-side source with --sbs")
    try:
        video.video_codec(output)                         # refuses an unknown extension before any work
        if camera:
            source = video.open_cameras(_camera_index(left, "LEFT"), _camera_index(right, "RIGHT"), sbs=sbs)
        else:
            _check_paths([p for p in (left, right) if p is not None], output, raw_dir)
            source = video.open_videos(left, right, sbs=sbs)
        try:
            built = matcher.build()
            with video.stop_on_interrupt() as stop, video.VideoSink(output, source.output_fps(every)) as sink:
                summary = video.run(built, source, sink, options=options, every=every, raw_dir=raw_dir, stop=stop)
                if summary.frames == 0:
                    raise video.VideoError(f"no frame could be read from {', '.join(source.names)}; check that "
                                           "the video is not empty or the camera delivers frames")
        finally:
            source.close()
    except user_errors as e:
        raise click.ClickException(str(e)) from None
    rng = summary.color_range
    click.echo(f"wrote {summary.frames} frames to {output} ({summary.frames_per_second:.2f} frames/s); colour "
               f"range {rng['vmin']:.4g}..{rng['vmax']:.4g} px ({rng['cmap']}): pass --vmin/--vmax to reuse it")
    if summary.interrupted:
        click.echo(f"stopped by Ctrl-C after {summary.frames} frames; {output} is complete up to there", err=True)
        raise SystemExit(INTERRUPTED_EXIT)


def _stream_command(name: str, summary: str) -> Callable[[Callable[..., Any]], click.Command]:
    """The options `video` and `camera` share around `run_stream`."""
    def decorate(fn: Callable[..., Any]) -> click.Command:
        for option in reversed([
            click.argument("left", type=click.Path(dir_okay=False, path_type=Path)),
            click.argument("right", required=False, type=click.Path(dir_okay=False, path_type=Path)),
            click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
                         help="The output video: .mp4, .avi or .mkv (lossless)."),
            click.option("--sbs", is_flag=True, help="LEFT is one side-by-side (left | right) source."),
            click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
                         help="Predict every N-th frame."),
            click.option("--raw-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                         help="Also write each frame's raw disparity as DIR/frame_<index>.npy."),
            matcher_options, sizing_options, picture_options]):
            fn = option(fn)
        fn.__doc__ = summary
        return click.command(name)(fn)
    return decorate


def run_stream(left: Path | None, right: Path | None, output: Path, *, camera: bool, sbs: bool, every: int,
               raw_dir: Path | None, spec: MatcherSpec, sizing: dict[str, Any], style: Style) -> None:
    """`run_video` with the options folded by the groups (messages on stderr)."""
    options = PredictOptions(**sizing, style=style)
    with messages_to_stderr():
        run_video(left, right, output, camera=camera, sbs=sbs, every=every, raw_dir=raw_dir, options=options,
                  matcher=spec, user_errors=USER_ERRORS)


@_stream_command("video", "Disparity video of two videos LEFT RIGHT (or one side-by-side LEFT with --sbs).")
def command(**kw: Any) -> None:
    run_stream(camera=False, **kw)


@_stream_command("camera", "Live disparity of OpenCV cameras LEFT RIGHT (indices such as 0 1, or one side-by-side "
                           "camera with --sbs) into a video; Ctrl-C stops cleanly.")
def camera_command(**kw: Any) -> None:
    run_stream(camera=True, **kw)
