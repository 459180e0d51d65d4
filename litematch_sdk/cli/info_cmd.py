"""`litematch info`: size and cost of a model variant, or the contents of an exported graph.

    litematch info --variant base [--size 384x1248] [--json]   # params, GMACs (torch)
    litematch info export/litematch-base.onnx [--json]         # metadata, I/O, ops (no torch)
    litematch info --calib rig.yaml [--json]                   # the rig's geometry and depth range in metres
    litematch info --open base [--backend B --device D --precision P --iters N]   # what would run, and why
"""
from __future__ import annotations

import importlib.util
import json
import textwrap
from pathlib import Path
from typing import Any

import click

from ..core.config import MIN_SIDE, PAD_MULTIPLE, VARIANTS
from .common import USER_ERRORS, backend_option, device_option, precision_option

#: The paper's evaluation size (KITTI, padded), at which GMACs are reported by default.
DEFAULT_SIZE = "384x1248"
#: Table 3's "GFLOPs" count MACs at ONE refinement iteration (its RAFT-Stereo row is RAFT-Stereo at
#: one), so info reports IR's GMACs at 1 iteration, per further iteration, and at the default.
PAPER_IR_ITERS = 1


def parse_size(value: str) -> tuple[int, int]:
    """'HxW' -> (H, W), each a multiple of PAD_MULTIPLE and at least MIN_SIDE."""
    try:
        h, w = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not HxW, e.g. {DEFAULT_SIZE}", param_hint="'--size'") from None
    if min(h, w) < MIN_SIDE or h % PAD_MULTIPLE or w % PAD_MULTIPLE:
        raise click.BadParameter(f"{value}: H and W must be multiples of {PAD_MULTIPLE} and at least {MIN_SIDE}",
                                 param_hint="'--size'")
    return h, w


def model_info(variant: str, iters: int | None, size: tuple[int, int]) -> dict[str, Any]:
    """Parameters (total and per paper component, beside the paper's figure) of a variant and its
    GMACs at 1x3xHxW (FlopCounterMode, MACs = FLOPs/2) beside Table 3's; IR at its iteration count,
    at one iteration (what Table 3 counts) and per further iteration."""
    import torch

    from ..evaluation.latency import count_macs
    from ..model import build_model
    from ..model.budget import PAPER_GMACS, PAPER_TOTALS, component_table

    with torch.device("meta"):
        model = build_model(variant, iters)
    h, w = size
    info = {"variant": variant, "iters": model.cfg.ir_iters if variant == "ir" else None,
            "params": sum(p.numel() for p in model.parameters()),
            "paper_params": int(PAPER_TOTALS[variant] * 1e6),
            f"gmacs_{h}x{w}": round(count_macs(variant, iters, size) / 1e9, 3)}
    if variant == "ir":
        one, two = (count_macs(variant, n, size) / 1e9 for n in (PAPER_IR_ITERS, PAPER_IR_ITERS + 1))
        info[f"gmacs_{h}x{w}_at_{PAPER_IR_ITERS}_iter"] = round(one, 3)
        info[f"gmacs_{h}x{w}_per_iter"] = round(two - one, 3)
    info["paper_gmacs_384x1248"] = PAPER_GMACS[variant]
    info["components"] = component_table(model)
    return info


def _model_text(info: dict[str, Any]) -> list[str]:
    lines = [f"{k:<28} {v}" for k, v in info.items() if k != "components"]
    lines.append(f"{'component':<26} {'modules':<22} {'ours':>10} {'paper':>10} {'ratio':>6}")
    lines += [f"{r['component']:<26} {'+'.join(r['modules']):<22} {r['params']:>10,} {r['paper_params']:>10,} "
              f"{r['ratio']:>6.2f}" for r in info["components"]]
    return lines


#: onnxruntime's element type names -> numpy's, as `onnx_meta.graph_summary` reports them.
_ORT_DTYPES = {"float": "float32", "double": "float64"}
NO_OPS = "not listed: install onnx (it comes with litematch-sdk[torch]) to list them"


def _onnx_summary(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Metadata and `graph_summary` of an ONNX file read with onnx."""
    import onnx
    from google.protobuf.message import DecodeError

    from ..core.onnx_meta import graph_summary, read_metadata

    try:
        proto = onnx.load(str(path), load_external_data=False)
    except (DecodeError, OSError) as e:
        raise click.ClickException(f"cannot read {path} as an ONNX graph: {e}") from None
    if proto.ir_version == 0:                 # protobuf parses some garbage as an empty message
        raise click.ClickException(f"cannot read {path} as an ONNX graph: it has no IR version")
    return read_metadata(proto), graph_summary(proto)


def _ort_summary(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Metadata, inputs and outputs read by onnxruntime, for an install without onnx (the light
    install); the node count and op histogram are then None."""
    from ..backends.ort_backend import import_onnxruntime
    from ..core.onnx_meta import read_metadata

    ort = import_onnxruntime()
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    try:
        session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:                    # onnxruntime's load errors derive from Exception
        raise click.ClickException(f"cannot read {path} as an ONNX graph: {str(e).splitlines()[0]}") from None

    def io(v: Any) -> dict[str, Any]:
        dtype = v.type.removeprefix("tensor(").removesuffix(")")
        return {"name": v.name, "dtype": _ORT_DTYPES.get(dtype, dtype), "shape": list(v.shape)}

    return read_metadata(session), {"inputs": [io(v) for v in session.get_inputs()],
                                    "outputs": [io(v) for v in session.get_outputs()],
                                    "node_count": None, "op_histogram": None}


def graph_info(path: Path) -> dict[str, Any]:
    """Metadata, inputs/outputs, node count and op histogram of an ONNX file (imports onnx, not
    torch; without onnx, onnxruntime reads all but the nodes)."""
    from ..core.onnx_meta import missing_keys

    has_onnx = importlib.util.find_spec("onnx") is not None
    meta, summary = _onnx_summary(path) if has_onnx else _ort_summary(path)
    return {"path": str(path), "size_bytes": path.stat().st_size, "metadata": meta,
            "missing_metadata": missing_keys(meta), **summary}


def _graph_text(info: dict[str, Any]) -> list[str]:
    lines = [f"{info['path']}  ({info['size_bytes'] / 1e6:.1f} MB)", "metadata:"]
    lines += [f"  {k:<21} {json.dumps(v)}" for k, v in info["metadata"].items() if k != "config"]
    if "config" in info["metadata"]:
        lines += textwrap.wrap(json.dumps(info["metadata"]["config"]), 100, initial_indent="  config                ",
                               subsequent_indent=" " * 24)
    if info["missing_metadata"]:
        lines.append(f"  (not a litematch export: no {', '.join(info['missing_metadata'])})")
    for kind in ("inputs", "outputs"):
        lines.append(f"{kind}:")
        lines += [f"  {v['name']:<12} {v['dtype']:<8} {v['shape']}" for v in info[kind]]
    if info["op_histogram"] is None:
        return lines + [f"nodes: {NO_OPS}"]
    ops = ", ".join(f"{op} {n}" for op, n in info["op_histogram"].items())
    lines.append(f"nodes: {info['node_count']}")
    lines += textwrap.wrap(ops, 100, initial_indent="ops:   ", subsequent_indent="       ")
    return lines


def calib_info(calib: tuple[Path, ...], unit: str | None) -> dict[str, Any]:
    """A calibration's rectified geometry and the depth range it measures with the shipped models'
    disparity limit (`geometry.depth_limits`)."""
    from ..camera import CalibrationError, StereoRig
    from ..core.config import LiteMatchConfig
    from ..geometry.depth_limits import FAR_LIMIT_M, depth_limits
    from ..geometry.pointcloud import METRES_PER_UNIT

    try:
        rig = StereoRig.from_file(*calib, unit=unit)
        # a rectified rig's focal length, baseline and doffs do not depend on the image size
        g = rig.rectification(rig.size or ((2, 2) if rig.rectified else None))
    except CalibrationError as e:
        raise click.ClickException(str(e)) from None
    max_disp = LiteMatchConfig().max_disp
    limits = depth_limits(g.focal, g.baseline, g.doffs, g.unit, max_disp)
    metres = METRES_PER_UNIT[g.unit]
    return {**rig.describe(), "focal_px": g.focal, "doffs_px": g.doffs, "max_disparity_px": max_disp,
            "far_limit_m": FAR_LIMIT_M, "depth_range_m": {"near": limits.near and limits.near * metres,
                                                           "far": limits.far * metres},
            "disparity_floor_px": limits.floor_px}


def _calib_text(info: dict[str, Any]) -> list[str]:
    r = info["depth_range_m"]
    return [f"{info['source']}: {'rectified' if info['rectified'] else 'raw'} rig, size {info['size'] or '(any)'}",
            f"  focal {info['focal_px']:.2f} px, baseline {info['baseline']:g} {info['unit']}, doffs "
            f"{info['doffs_px']:g} px",
            f"  measurable depth {r['near']:.3g} m (at {info['max_disparity_px']} px, full resolution) to "
            f"{r['far']:.3g} m (at the {info['disparity_floor_px']:.2f} px floor; far limit "
            f"{info['far_limit_m']:g} m, disparities of at least 0.5 px)",
            "  depth files, point clouds and /v1/depth keep this range unless --max-depth / max_depth is given"]


def open_plan_info(model: str, backend: str, device: str, iters: int | None, precision: str) -> dict[str, str]:
    """The plan `StereoMatcher(model, ...)` would carry out (runtime, source, precision, device, why),
    made without loading weights or a runtime."""
    from ..backends.planning import OpenRequest, plan

    try:
        return plan(OpenRequest(model, backend, device, iters=iters, precision=precision)).as_dict()
    except USER_ERRORS as e:
        raise click.ClickException(str(e)) from None


@click.command("info")
@click.argument("graph", required=False, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--variant", type=click.Choice(VARIANTS), default=None, help="Describe this model variant.")
@click.option("--open", "open_model", default=None, metavar="MODEL",
              help="Say how MODEL (a name, .pt or .onnx) would be opened with --backend/--device/--precision: "
                   "the runtime, the source of the network, the precision and why.")
@click.option("--iters", type=click.IntRange(min=1), default=None, help="IR iterations (ir only).")
@click.option("--size", default=None, help=f"Input size HxW of the GMACs count. [default: {DEFAULT_SIZE}]")
@click.option("--calib", multiple=True, type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Describe this calibration (twice for ROS left + right): its geometry and depth range in metres.")
@click.option("--calib-unit", type=click.Choice(["m", "cm", "mm"]), default=None,
              help="Length unit of the calibration's baseline when the file does not say. [default: m]")
@backend_option()
@device_option()
@precision_option("With --open: the precision asked for.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def command(graph: Path | None, variant: str | None, open_model: str | None, iters: int | None, size: str | None,
            calib: tuple[Path, ...], calib_unit: str | None, backend: str, device: str, precision: str,
            as_json: bool) -> None:
    """Params and GMACs of --variant, the metadata, I/O and ops of an exported GRAPH (.onnx), the
    geometry and measurable depth range of a --calib file, or how --open MODEL would run."""
    if calib:
        if graph is not None or variant is not None or open_model is not None or len(calib) > 2:
            raise click.UsageError("--calib describes a calibration (once, or twice for ROS left + right) on its "
                                   "own; drop GRAPH / --variant / --open")
        info = calib_info(calib, calib_unit)
        click.echo(json.dumps(info, indent=2) if as_json else "\n".join(_calib_text(info)))
        return
    if [graph, variant, open_model].count(None) != 2:
        raise click.UsageError("give one of GRAPH (an .onnx file), --variant base|ir, --calib FILE or --open MODEL")
    if open_model is not None:
        info = open_plan_info(open_model, backend, device, iters, precision)
        click.echo(json.dumps(info, indent=2) if as_json else "\n".join(f"{k + ':':10} {v}" for k, v in info.items()))
        return
    if graph is not None:
        if iters is not None or size is not None:
            raise click.UsageError("--iters and --size describe a --variant; an exported GRAPH has them fixed")
        info = graph_info(graph)
        click.echo(json.dumps(info, indent=2) if as_json else "\n".join(_graph_text(info)))
        return
    if iters is not None and variant != "ir":
        raise click.UsageError("--iters applies only to --variant ir; the base model is single-pass")
    info = model_info(variant, iters, parse_size(size or DEFAULT_SIZE))
    click.echo(json.dumps(info, indent=2) if as_json else "\n".join(_model_text(info)))
