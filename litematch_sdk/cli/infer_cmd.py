"""`litematch infer`: disparity for one stereo pair or a batch of pairs.

The command is the flags and the dispatch; each mode runs in its own module: one pair
(`infer_pair`), a batch here or on Ray (`infer_batch`, `infer_ray`). The model, size and picture
options are `option_groups`'s (shared with `litematch video` and `litematch camera`), the camera
options `depth_outputs`'s. ``--video`` / ``--camera`` (and ``--sbs``, ``--every``, ``--raw-dir``)
still run those commands for one release, with a deprecation message.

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

from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from ..runtime.viz import Style
from .depth_outputs import MetricOutputs, metric_options
from .option_groups import matcher_options, picture_options, sizing_options

#: The stream flags `litematch video` / `litematch camera` took over, still read here for one release.
LEGACY_STREAM = "litematch.legacy_stream"
DEPRECATED = ("litematch infer --video / --camera are deprecated and will be removed in the next release: "
              "use `litematch video LEFT RIGHT -o OUT` or `litematch camera 0 1 -o OUT` (same options)")


def _mode(left: Path | None, right: Path | None, dirs: tuple[Any, Any], globs: tuple[Any, Any],
          manifest: Path | None) -> str:
    given = {"pair": (left, right), "dirs": dirs, "globs": globs, "manifest": (manifest,)}
    full = [k for k, v in given.items() if all(x is not None for x in v)]
    partial = [k for k, v in given.items() if any(x is not None for x in v) and k not in full]
    if len(full) != 1 or partial:
        raise click.UsageError("give either LEFT RIGHT, or --left-dir and --right-dir, or --left-glob and "
                               "--right-glob, or --manifest (exactly one of these)")
    return full[0]


def _check_labels(style: Style, metric_kw: dict[str, Any]) -> None:
    """--fx used by a picture or a metric output, and not with a calibration (which gives it)."""
    metric = any(metric_kw[k] is not None for k in ("depth", "ply", "min_depth", "max_depth", "cx", "cy", "doffs"))
    if style.fx is not None and not (style.colorbar or style.panel or metric):
        raise click.UsageError("--fx/--baseline label the colour bar and the panel's depth, and give --depth and "
                               "--ply of a rectified pair: add --colorbar, --panel, --depth or --ply")
    if style.fx is not None and metric_kw["calib"]:
        raise click.UsageError("--calib gives the focal length, baseline and principal-point offset of the metres: "
                               "drop --fx/--baseline")


def _keep_legacy(ctx: click.Context, param: click.Parameter, value: Any) -> None:
    ctx.meta.setdefault(LEGACY_STREAM, {})[param.name] = value


def _legacy_option(*decls: str, **attrs: Any) -> Any:
    return click.option(*decls, hidden=True, expose_value=False, callback=_keep_legacy, **attrs)


def _run_legacy_stream(left: Path | None, right: Path | None, output: Path, metric_kw: dict[str, Any],
                       **groups: Any) -> bool:
    """Run an old ``--video`` / ``--camera`` call as `litematch video` / `camera` would; False when it is none."""
    legacy = click.get_current_context().meta.get(LEGACY_STREAM, {})
    stream = {k: legacy.get(k) for k in ("sbs", "every", "raw_dir")}
    if not (legacy.get("video") or legacy.get("camera")):
        if stream["sbs"] or stream["every"] not in (None, 1) or stream["raw_dir"] is not None:
            raise click.UsageError("--sbs, --every and --raw-dir belong to `litematch video` and `litematch camera`")
        return False
    click.echo(DEPRECATED, err=True)
    if any(v not in (None, ()) for v in metric_kw.values()):
        raise click.UsageError("--calib, --depth, --ply and the filters apply to image pairs, not --video/--camera")
    from .video_cmd import run_stream

    run_stream(left, right, output, camera=bool(legacy.get("camera")), sbs=bool(stream["sbs"]),
               every=stream["every"] or 1, raw_dir=stream["raw_dir"], **groups)
    return True


@click.command("infer")
@click.argument("left", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.argument("right", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Coloured disparity image (one pair) or output directory (batch).")
@matcher_options
@click.option("--raw", default=None, help="Also write raw disparity: .pfm, .npy or .png (KITTI 16-bit).")
@click.option("--confidence", default=None, help="Also write the confidence as an 8-bit grey image.")
@sizing_options
@click.option("--local-search/--no-local-search", default=False, show_default=True,
              help="Refine the disparity at the input's resolution: snap it to a census-cost minimum within +-4 px "
                   "where that minimum is distinct (the network's 1-3 px misplacements; for a model without the "
                   "learned full-resolution stage, such as ir).")
@picture_options
@_legacy_option("--video", is_flag=True, default=None)
@_legacy_option("--camera", is_flag=True, default=None)
@_legacy_option("--sbs", is_flag=True, default=None)
@_legacy_option("--every", type=click.IntRange(min=1), default=None)
@_legacy_option("--raw-dir", type=click.Path(file_okay=False, path_type=Path), default=None)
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
def command(left: Path | None, right: Path | None, output: Path, spec: Any, raw: str | None, confidence: str | None,
            sizing: dict[str, Any], local_search: bool, style: Style, left_dir: Path | None, right_dir: Path | None,
            left_glob: str | None, right_glob: str | None, manifest: Path | None, ray_address: str | None,
            workers: int, cpus_per_worker: int, metric_kw: dict[str, Any]) -> None:
    """Predict disparity for LEFT RIGHT, or for a batch of pairs (--left-dir/--right-dir, globs or
    --manifest), on this machine or, with --ray, on a Ray cluster (resumable: done pairs are skipped).
    Videos and cameras: `litematch video`, `litematch camera`."""
    _check_labels(style, metric_kw)
    if _run_legacy_stream(left, right, output, metric_kw, spec=spec, sizing=sizing, style=style):
        return None
    mode = _mode(left, right, (left_dir, right_dir), (left_glob, right_glob), manifest)
    if ray_address is not None and mode == "pair":
        raise click.UsageError("--ray runs batches: give --left-dir/--right-dir, globs or --manifest")
    if ray_address is not None and spec.threads is not None:
        raise click.UsageError("with --ray each actor runs --cpus-per-worker threads: drop --threads")
    metric = MetricOutputs.from_options(batch=mode != "pair", fx=style.fx, baseline=style.baseline, **metric_kw)
    if metric.rig is not None:          # the rig labels metres (with its doffs), --fx/--baseline or --calib
        style = replace(style, fx=None, baseline=None)
    options = metric.options(**sizing, local_search=local_search, style=style)
    if mode == "pair":
        from .infer_pair import run_pair

        return run_pair(left, right, output, raw, confidence, metric, spec, options)
    from .infer_batch import run_batch

    ray = None if ray_address is None else {"address": ray_address, "workers": workers,
                                            "cpus_per_worker": cpus_per_worker, "random_weights": spec.random_init}
    sources = {"dirs": (left_dir, right_dir), "globs": (left_glob, right_glob), "manifest": manifest}
    return run_batch(mode, output, raw, confidence, metric, sources, spec, options, ray)
