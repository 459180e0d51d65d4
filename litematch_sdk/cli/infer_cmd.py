"""`litematch infer`: disparity for one stereo pair or a batch of pairs.

The command is the flags and the dispatch; each mode runs in its own module: one pair
(`infer_pair`), a batch here or on Ray (`infer_batch`, `infer_ray`), video and cameras
(`infer_video`); the camera options are `depth_outputs`'s and the shared helpers `common`'s.

One pair:  ``litematch infer LEFT RIGHT -o OUT.png [--raw OUT.pfm] [--confidence CONF.png]``
Batch:     ``litematch infer --left-dir L --right-dir R -o OUTDIR`` (pairs share a stem),
           ``litematch infer --left-glob 'l/*.png' --right-glob 'r/*.png' -o OUTDIR`` (by stem) or
           ``litematch infer --manifest pairs.csv -o OUTDIR`` (columns left,right[,name]; or JSONL).
Cluster:   any batch with ``--ray local|auto|ADDRESS --workers N`` runs on Ray (`litematch_sdk.ray_inference`),
           every option included, writing the same files.

In batch mode each pair writes ``OUTDIR/<name>.png`` (coloured disparity; the name is the pair's key,
``p0`` for ``p0_left.png`` + ``p0_right.png`` (`litematch_sdk.io.pairing`), or a manifest's name), and
``--raw`` / ``--confidence`` take only an extension (e.g. ``--raw .pfm``) and write
``<name>_disp.<ext>`` / ``<name>_conf.<ext>``. A failing pair is reported and skipped, and so is an
image without a partner (pairing by stem: `litematch_sdk.io.stems`); the exit code is then 1. Every
output is checked before the model runs (`litematch_sdk.io.targets`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ..core.config import MAX_IR_ITERS, VARIANTS
from ..runtime.matcher import MatcherSpec
from ..runtime.options import PredictOptions
from ..runtime.viz import COLORMAPS, Style
from .common import USER_ERRORS, backend_option, device_option, messages_to_stderr, precision_option
from .depth_outputs import MetricOutputs, metric_options


def _mode(left: Path | None, right: Path | None, dirs: tuple[Any, Any], globs: tuple[Any, Any],
          manifest: Path | None) -> str:
    given = {"pair": (left, right), "dirs": dirs, "globs": globs, "manifest": (manifest,)}
    full = [k for k, v in given.items() if all(x is not None for x in v)]
    partial = [k for k, v in given.items() if any(x is not None for x in v) and k not in full]
    if len(full) != 1 or partial:
        raise click.UsageError("give either LEFT RIGHT, or --left-dir and --right-dir, or --left-glob and "
                               "--right-glob, or --manifest (exactly one of these)")
    return full[0]


def _style(cmap: str, vmin: float | None, vmax: float | None, colorbar: bool, panel: bool, fx: float | None,
           baseline: float | None, metric_kw: dict[str, Any]) -> Style:
    """The picture options, checked: a known colour map, two different bounds, fx with baseline
    (and not with a calibration, which gives both), and fx used by a picture or a metric output."""
    calib = metric_kw["calib"]
    metric = any(metric_kw[k] is not None for k in ("depth", "ply", "min_depth", "max_depth", "cx", "cy", "doffs"))
    if cmap.lower() not in COLORMAPS:
        raise click.ClickException(f"unknown colour map {cmap!r}; choose one of {', '.join(sorted(COLORMAPS))}")
    if vmin is not None and vmax is not None and vmin >= vmax:
        raise click.UsageError(f"--vmin {vmin:g} must be below --vmax {vmax:g}")
    if (fx is None) != (baseline is None):
        raise click.UsageError("give --fx and --baseline together (focal length in px, baseline in m)")
    if fx is not None and not (colorbar or panel or metric):
        raise click.UsageError("--fx/--baseline label the colour bar and the panel's depth, and give --depth and "
                               "--ply of a rectified pair: add --colorbar, --panel, --depth or --ply")
    if fx is not None and calib:
        raise click.UsageError("--calib gives the focal length, baseline and principal-point offset of the metres: "
                               "drop --fx/--baseline")
    return Style(cmap, vmin, vmax, colorbar, panel, fx, baseline)


@click.command("infer")
@click.argument("left", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.argument("right", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Coloured disparity image (one pair) or output directory (batch).")
@click.option("--model", default=None,
              help="Manifest name or alias, checkpoint (.pt) or exported graph (.onnx). [default: --variant]")
@click.option("--variant", type=click.Choice(VARIANTS), default=None, help="Model variant. [default: base]")
@click.option("--iters", type=click.IntRange(1, MAX_IR_ITERS), default=None,
              help=f"IR iterations (ir variant only; 1 to {MAX_IR_ITERS}, default 4).")
@backend_option()
@precision_option("Compute precision (fp32 / fp16 accepted for f32 / f16); auto = f32 on every backend "
                  "(bf16 is opt-in: faster on AMX / AVX512-BF16 CPUs, outside the 0.02 px contract).")
@device_option()
@click.option("--cmap", default="turbo", show_default=True, help="Colour map of the disparity image.")
@click.option("--raw", default=None, help="Also write raw disparity: .pfm, .npy or .png (KITTI 16-bit).")
@click.option("--confidence", default=None, help="Also write the confidence as an 8-bit grey image.")
@click.option("--scale", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Resize the pair by this factor for the network (e.g. 0.5); outputs keep the input size.")
@click.option("--max-side", type=click.IntRange(min=1), default=None,
              help="Shrink the pair so its longest side is at most this many pixels.")
@click.option("--max-disparity", type=click.FloatRange(min=0, min_open=True), default=None, metavar="PX",
              help="The largest disparity expected (input px): the pair is shrunk until it fits the network's "
                   "range (192 px at full size); with --max-side the smaller of the two.")
@click.option("--swap", is_flag=True,
              help="The pair was given right view first: exchange the views (a low-confidence result checks both "
                   "orders and warns when they look swapped).")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="Intra-op CPU threads of the backend (every backend). [default: OMP_NUM_THREADS if set, else "
                   "the runtime's own: one per core]")
@click.option("--random-weights", is_flag=True, help="Use an UNTRAINED random model (testing only).")
@click.option("--panel", is_flag=True,
              help="Write a report panel: left image, disparity and confidence with colour bars (+ depth with "
                   "--calib or --fx).")
@click.option("--colorbar", is_flag=True,
              help="Add a labelled colour bar (px; metres with --calib, or --fx and --baseline).")
@click.option("--vmin", type=float, default=None, help="Disparity (px) of the first colour. [default: 1st percentile]")
@click.option("--vmax", type=float, default=None, help="Disparity (px) of the last colour. [default: 99th percentile]")
@click.option("--fx", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Focal length in pixels of a rectified pair (with --baseline): label the colour bar and the "
                   "panel in metres, and give --depth / --ply without --calib.")
@click.option("--baseline", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Camera baseline in metres (with --fx).")
@click.option("--video", is_flag=True,
              help="LEFT RIGHT are videos (or LEFT one side-by-side video with --sbs); -o is a .mp4/.avi/.mkv video.")
@click.option("--camera", is_flag=True,
              help="LEFT RIGHT are OpenCV camera indices (or LEFT one side-by-side camera with --sbs); Ctrl-C stops.")
@click.option("--sbs", is_flag=True, help="With --video/--camera: one side-by-side (left | right) source.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --video/--camera: predict every N-th frame.")
@click.option("--raw-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="With --video/--camera: also write each frame's raw disparity as DIR/frame_<index>.npy.")
@click.option("--left-dir", type=click.Path(file_okay=False, path_type=Path), default=None)
@click.option("--right-dir", type=click.Path(file_okay=False, path_type=Path), default=None)
@click.option("--left-glob", default=None,
              help="Batch: pattern of left images, paired with --right-glob by stem (a_left/a_right, im0/im1, L/R).")
@click.option("--right-glob", default=None)
@click.option("--manifest", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Batch: a CSV (header left,right[,name]) or JSONL list of pairs; paths relative to it.")
@click.option("--ray", "ray_address", default=None, metavar="local|auto|ADDRESS",
              help="Batch on Ray: 'local' starts Ray here, 'auto' joins the running cluster, or a cluster address.")
@click.option("--workers", type=click.IntRange(min=1), default=2, show_default=True,
              help="With --ray: actors, each holding one loaded model.")
@click.option("--cpus-per-worker", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --ray: CPUs reserved per actor, also its thread count.")
@metric_options
def command(left: Path | None, right: Path | None, output: Path, model: str | None, variant: str | None,
            iters: int | None, backend: str, precision: str, device: str, cmap: str, raw: str | None,
            confidence: str | None,
            scale: float | None, max_side: int | None, max_disparity: float | None, swap: bool, threads: int | None,
            random_weights: bool, panel: bool,
            left_dir: Path | None, right_dir: Path | None, left_glob: str | None, right_glob: str | None,
            manifest: Path | None, ray_address: str | None, workers: int, cpus_per_worker: int,
            colorbar: bool, vmin: float | None, vmax: float | None, fx: float | None, baseline: float | None,
            video: bool, camera: bool, sbs: bool, every: int, raw_dir: Path | None,
            **metric_kw: Any) -> None:
    """Predict disparity for LEFT RIGHT, or for a batch of pairs (--left-dir/--right-dir, globs or
    --manifest), on this machine or, with --ray, on a Ray cluster (resumable: done pairs are skipped)."""
    style = _style(cmap, vmin, vmax, colorbar, panel, fx, baseline, metric_kw)
    spec = MatcherSpec(model or variant or "base", backend=backend, device=device, variant=variant, iters=iters,
                       precision=precision, threads=threads, random_init=random_weights)
    if (video or camera) and any(v not in (None, ()) for v in metric_kw.values()):
        raise click.UsageError("--calib, --depth, --ply and the filters apply to image pairs, not --video/--camera")
    if video or camera:
        from .infer_video import run_video

        with messages_to_stderr():
            return run_video(left, right, output, camera=camera, sbs=sbs, every=every, raw_dir=raw_dir,
                             options=PredictOptions(scale=scale, max_side=max_side, max_disparity=max_disparity,
                                                    swap=swap, style=style),
                             matcher=spec, user_errors=USER_ERRORS)
    if sbs or every != 1 or raw_dir is not None:
        raise click.UsageError("--sbs, --every and --raw-dir apply to --video and --camera")
    mode = _mode(left, right, (left_dir, right_dir), (left_glob, right_glob), manifest)
    if ray_address is not None and mode == "pair":
        raise click.UsageError("--ray runs batches: give --left-dir/--right-dir, globs or --manifest")
    if ray_address is not None and threads is not None:
        raise click.UsageError("with --ray each actor runs --cpus-per-worker threads: drop --threads")
    if scale is not None and max_side is not None:
        raise click.UsageError("give either --scale or --max-side, not both")
    if scale is not None and max_disparity is not None:
        raise click.UsageError("--max-disparity picks the scale: give either --scale or --max-disparity")
    metric = MetricOutputs.from_options(batch=mode != "pair", fx=fx, baseline=baseline, **metric_kw)
    if metric.rig is not None:          # the rig labels metres (with its doffs), --fx/--baseline or --calib
        style = Style(cmap, vmin, vmax, colorbar, panel)
    options = metric.options(scale=scale, max_side=max_side, max_disparity=max_disparity, swap=swap, style=style)
    if mode == "pair":
        from .infer_pair import run_pair

        return run_pair(left, right, output, raw, confidence, metric, spec, options)
    from .infer_batch import run_batch

    ray = None if ray_address is None else {"address": ray_address, "workers": workers,
                                            "cpus_per_worker": cpus_per_worker, "random_weights": random_weights}
    sources = {"dirs": (left_dir, right_dir), "globs": (left_glob, right_glob), "manifest": manifest}
    return run_batch(mode, output, raw, confidence, metric, sources, spec, options, ray)
