"""`litematch export`: the model as a verified ONNX graph (see export/README.md for its contract).

    litematch export --variant base                      # export/litematch-base.onnx, dynamic H, W
    litematch export --variant ir --iters 8 --precision f16   # export/litematch-ir-it8-fp16.onnx
    litematch export --variant base --static --height 384 --width 1248 --batch 2
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import click

from ..backends import registry
from ..core.config import VARIANTS
from ..core.extras import require
from ..core.onnx_meta import DEFAULT_OPSET
from .common import precision_option

RANDOM_WARNING = ("WARNING: exporting a RANDOMLY INITIALISED model (--random-weights). Its disparities are "
                  "meaningless; the graph's metadata says random_init=true. Use it for testing only.")


def default_output(variant: str, iters: int | None, fp16: bool, static_size: tuple[int, int] | None) -> Path:
    """export/litematch-{variant}[-it{N}][-fp16][-{H}x{W}].onnx, relative to the working directory."""
    parts = [f"litematch-{variant}"]
    if iters is not None:
        parts.append(f"it{iters}")
    if fp16:
        parts.append("fp16")
    if static_size is not None:
        parts.append(f"{static_size[0]}x{static_size[1]}")
    return Path("export") / f"{'-'.join(parts)}.onnx"


def _check_options(variant: str | None, iters: int | None, weights: str | None, random_weights: bool,
                   static: bool, height: int | None, width: int | None, batch: int | None,
                   dynamic_batch: bool) -> None:
    """Refuse contradictory or incomplete option sets before any work is done."""
    if variant is None and weights is None:
        raise click.UsageError("give --variant base|ir (or --weights NAME|PATH)")
    if random_weights and weights is not None:
        raise click.UsageError("--random-weights and --weights exclude each other: a random model has no weights")
    if random_weights and variant is None:
        raise click.UsageError("--random-weights needs --variant base|ir")
    if iters is not None and variant == "base":
        raise click.UsageError("--iters applies only to --variant ir; the base model is single-pass")
    if static and (height is None or width is None):
        raise click.UsageError("--static needs --height H and --width W (multiples of 32)")
    if batch is not None and dynamic_batch:
        raise click.UsageError("--batch fixes the batch size; it cannot be combined with --dynamic-batch")
    if height is not None or width is not None:
        from ..exporting.export import DEFAULT_EXAMPLE_SIZE, check_size

        try:
            check_size(height or DEFAULT_EXAMPLE_SIZE[0], width or DEFAULT_EXAMPLE_SIZE[1], dynamic=not static)
        except ValueError as e:
            raise click.UsageError(f"--height/--width: {e}") from None


def _load(variant: str | None, iters: int | None, weights: str | None, random_weights: bool) -> tuple[Any, Any]:
    from ..weights import load_model

    try:
        return load_model(weights or variant, variant=variant, iters=iters, random_init=random_weights)
    except (ValueError, OSError) as e:
        raise click.ClickException(str(e)) from None


def _origin(report: Any) -> tuple[str, str]:
    """The summary's "export time" and "parity" lines for a graph copied instead of exported."""
    if report.shipped is not None:
        return (f"none: a copy of the shipped graph of {report.shipped} ({report.reused}), its size, sha256 and "
                "metadata checked against the manifest entry",
                "checked when the graph was registered (`litematch weights add-graph`)")
    return f"none: a copy of the verified cached export {report.reused}", "checked when it was exported into the cache"


def _summary(report: Any) -> list[str]:
    meta = report.metadata
    shape = "dynamic H, W (multiples of 32)" if meta["dynamic"] else f"static {meta['height']}x{meta['width']}"
    batch = "dynamic batch" if meta["batch"] is None else f"batch {meta['batch']}"
    took, checked = _origin(report) if report.reused is not None else (
        f"{report.seconds:.1f} s" + ("" if report.verify_seconds is None
                                     else f" (+ {report.verify_seconds:.1f} s verification)"),
        "not verified (--no-verify)")
    lines = [f"wrote {report.path}",
             f"  size         {report.size_bytes / 1e6:.1f} MB",
             f"  export time  {took}",
             f"  graph        {report.node_count} nodes, opset {meta['opset']}, {meta['precision']}, {shape}, {batch}"
             + ("" if meta["iters"] is None else f", {meta['iters']} IR iterations"),
             f"  top ops      {', '.join(f'{op} {n}' for op, n in list(report.op_histogram.items())[:8])}"]
    when = f" ({checked})" if report.reused is not None else ""
    lines += [f"  parity       {p}{when}" for p in report.parity] or [f"  parity       {checked}"]
    lines += ["run it:", f"  litematch infer left.png right.png --model {report.path} -o disp.png"]
    return lines


def _openvino_check(report: Any, precision: str) -> str:
    """Compile the written graph with OpenVINO (into its verified cache) and compare it with onnxruntime."""
    import numpy as np

    from ..backends import BackendError
    from ..backends.openvino_backend import OpenVinoBackend
    from ..backends.ort_backend import OrtBackend
    from ..exporting.export import DEFAULT_EXAMPLE_SIZE, fixture_pair

    meta = report.metadata
    size = DEFAULT_EXAMPLE_SIZE if meta["dynamic"] else (meta["height"], meta["width"])
    left, right = fixture_pair(*size, meta["batch"] or 1, max_disp=meta["max_disp"])
    try:
        ov = OpenVinoBackend(report.path, precision)
        diff = np.abs(ov.run(left, right)[0] - OrtBackend(report.path).run(left, right)[0])
    except BackendError as e:
        raise click.ClickException(str(e)) from None
    return (f"  openvino     {ov.precision}, compiled into {ov.cache_dir}; disparity vs onnxruntime at "
            f"{size[0]}x{size[1]}: mean |diff| {diff.mean():.3g} px, max {diff.max():.3g} px")


@click.command("export")
@click.option("--variant", type=click.Choice(VARIANTS), default=None,
              help="Model variant. [default: the one of --weights]")
@click.option("--iters", type=click.IntRange(min=1), default=None,
              help="IR iterations, fixed in the graph (ir only). [default: the checkpoint's]")
@click.option("--weights", default=None, help="Manifest name/alias or checkpoint path. [default: --variant]")
@click.option("--random-weights", is_flag=True, help="Export an UNTRAINED random model (testing only).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Output .onnx file. [default: export/litematch-{variant}[-it{N}][-fp16][-{H}x{W}].onnx]")
@click.option("--opset", type=click.IntRange(min=DEFAULT_OPSET), default=DEFAULT_OPSET, show_default=True)
@click.option("--dynamic/--static", default=True, show_default=True,
              help="Dynamic H, W (multiples of 32), or a fixed --height x --width.")
@click.option("--height", type=int, default=None,
              help="Static height; with --dynamic, only the height traced and verified at.")
@click.option("--width", type=int, default=None,
              help="Static width; with --dynamic, only the width traced and verified at.")
@click.option("--batch", type=click.IntRange(min=1), default=None, help="Static batch size. [default: 1]")
@click.option("--dynamic-batch", is_flag=True, help="Leave the batch dimension dynamic.")
@click.option("--fp16", is_flag=True, hidden=True, help="Deprecated spelling of --precision f16.")
@click.option("--verify/--no-verify", default=True, show_default=True,
              help="Check the graph and compare onnxruntime with torch before writing it.")
@click.option("--backend", type=click.Choice(registry.graph_backends()), default="onnxruntime", show_default=True,
              help="The runtime to prepare the graph for: openvino also compiles it at --precision (filling the "
                   "compiled-model cache, so the first prediction starts fast) and reports it against onnxruntime.")
@precision_option("The graph's precision (f16 / fp16: half precision inside, float32 inputs and outputs; auto = "
                  "f32); with --backend openvino, the precision OpenVINO compiles the f32 graph in (auto = f32; "
                  "bf16 is opt-in where the CPU has it natively).")
def command(variant: str | None, iters: int | None, weights: str | None, random_weights: bool, output: Path | None,
            opset: int, dynamic: bool, height: int | None, width: int | None, batch: int | None,
            dynamic_batch: bool, fp16: bool, verify: bool, backend: str, precision: str) -> None:
    """Export LiteMatch to a single-file ONNX graph (no DFT op, metadata included), verified by default.

    A released checkpoint named with the default options (e.g. ``--variant ir --iters 4``) gets a copy
    of the verified graph its manifest entry ships, in seconds; other weights or options are traced.
    Needs torch (pip install "litematch-sdk[torch]").
    """
    require("torch", "`litematch export`")
    _check_options(variant, iters, weights, random_weights, not dynamic, height, width, batch, dynamic_batch)
    fp16 = _graph_fp16(fp16, backend, precision)
    if random_weights:
        click.secho(RANDOM_WARNING, fg="red", bold=True, err=True)
    from ..exporting import cache as export_cache

    fits = export_cache.cache_fits(random_init=random_weights, dynamic=dynamic, height=height, width=width,
                                   batch=batch, dynamic_batch=dynamic_batch, fp16=fp16, opset=opset)
    entry = _shipped_entry(variant, iters, weights) if fits else None
    if entry is not None:
        path = output or default_output(entry["variant"], entry["graph"]["iters"], False, None)
        report = _copy_shipped(entry, path)
    else:
        model, info = _load(variant, iters, weights, random_weights)
        path = output or default_output(info.variant, info.iters, fp16, None if dynamic else (height, width))
        source = "random weights" if info.random_init else f"weights {info.name}"
        click.echo(f"exporting {info.variant} ({source}) to {path} ...")
        report = _export(model, info, path, fits=fits and not info.random_init, verify=verify,
                         options=dict(opset=opset, dynamic=dynamic, height=height, width=width, batch=batch or 1,
                                      dynamic_batch=dynamic_batch, fp16=fp16))
    for line in _summary(report):
        click.echo(line)
    if backend == "openvino":
        click.echo(_openvino_check(report, precision))
    if random_weights:
        click.secho(RANDOM_WARNING, fg="red", bold=True, err=True)


def _graph_fp16(fp16: bool, backend: str, precision: str) -> bool:
    """Whether the graph is stored in fp16, from --precision (and the deprecated --fp16)."""
    if fp16:                        # the old flag: an fp16 graph, whatever the backend compiles it in
        if precision not in ("auto", "f16"):
            raise click.UsageError(f"--fp16 and --precision {precision} disagree; use --precision f16 alone")
        click.echo("--fp16 is deprecated: use --precision f16", err=True)
        return True
    if backend != "onnxruntime":
        return False
    if precision == "bf16":
        raise click.UsageError("--precision bf16 applies to --backend openvino; onnxruntime runs an f32 or f16 "
                               "graph (--precision f16 for a half-precision graph)")
    return precision == "f16"


def _shipped_entry(variant: str | None, iters: int | None, weights: str | None) -> dict[str, Any] | None:
    """The manifest entry whose shipped f32 graph is the export asked for (the caller checked the options
    are the defaults it was exported with): a manifest name, not a path, of that variant and iterations."""
    from ..weights import graph_entry

    try:
        entry = graph_entry(weights or variant)
    except (ValueError, OSError):   # an unknown name: loading the weights says so
        return None
    if entry is None or entry["graph"]["precision"] != "fp32" or variant not in (None, entry["variant"]):
        return None
    return entry if iters in (None, entry["graph"]["iters"]) else None


def _copy_shipped(entry: dict[str, Any], path: Path) -> Any:
    """Copy `entry`'s shipped graph to `path`, checked against the entry first (size, sha256, metadata)."""
    from ..core.onnx_meta import read_metadata
    from ..exporting import cache as export_cache
    from ..weights import check_graph_metadata, fetch_graph

    click.echo(f"copying the shipped, verified graph of {entry['name']} to {path} (the weights and options match "
               "it; other options, or a checkpoint path, trace a new one) ...")
    try:
        graph = fetch_graph(entry)
        check_graph_metadata(read_metadata(graph), entry, graph)
        return export_cache.copy_report(graph, path, shipped=entry["name"])
    except (ValueError, OSError) as e:
        raise click.ClickException(str(e)) from None


def _export(model: Any, info: Any, path: Path, *, fits: bool, verify: bool, options: dict[str, Any]) -> Any:
    """Trace `model` to `path`; the graph the matcher caches (trained weights, f32, dynamic, the default
    trace size, batch 1) is reused when it verifies, else exported into the cache once and copied out."""
    from ..exporting import cache as export_cache
    from ..exporting.export import ExportError, export_onnx

    try:
        cached = export_cache.verified_cached(info.sha256, info.variant, info.iters) if fits else None
        if cached is not None:
            return export_cache.copy_report(cached, path)
        if fits and verify:
            cached, fresh = export_cache.export_into_cache(model, weights_sha256=info.sha256, variant=info.variant,
                                                           iters=info.iters)
            export_cache.copy_graph(cached, path)
            return dataclasses.replace(fresh, path=path)
        export_cache.say_notice(model, info.iters, verify)
        return export_onnx(model, path, verify=verify, weights_sha256=info.sha256, iters=info.iters,
                           random_init=info.random_init, **options)
    except (ValueError, OSError, ExportError) as e:
        raise click.ClickException(str(e)) from None
