"""Option groups the predicting commands share (`infer`, `video`, `camera`), each folded into one value.

A group adds its click options to a command and hands the command one argument built from them:
`matcher_options` a `MatcherSpec` (``spec``), `picture_options` a checked `Style` (``style``),
`sizing_options` the network-size keywords of `PredictOptions` (``sizing``). A command then reads as
what it does, and a flag added to a group reaches every command that has it.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import click

from ..core.config import MAX_IR_ITERS, VARIANTS
from ..runtime.matcher import MatcherSpec
from ..runtime.viz import COLORMAPS, Style
from .common import backend_option, device_option, precision_option


def folded(into: str, options: list[Callable[[Any], Any]], build: Callable[..., Any]) -> Callable[[Any], Any]:
    """A decorator adding `options` to a click command and passing ``build(**their values)`` as `into`."""
    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(command)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            kwargs[into] = build(**{n: kwargs.pop(n) for n in names})
            return command(*args, **kwargs)

        wrapper.__click_params__ = list(getattr(command, "__click_params__", []))   # type: ignore[attr-defined]
        before = len(wrapper.__click_params__)
        for option in reversed(options):
            option(wrapper)
        names = [p.name for p in wrapper.__click_params__[before:]]
        return wrapper
    return decorate


def _spec(model: str | None, variant: str | None, iters: int | None, backend: str, precision: str, device: str,
          threads: int | None, random_weights: bool) -> MatcherSpec:
    return MatcherSpec(model or variant or "base", backend=backend, device=device, variant=variant, iters=iters,
                       precision=precision, threads=threads, random_init=random_weights)


matcher_options = folded("spec", [
    click.option("--model", default=None,
                 help="Manifest name or alias, checkpoint (.pt) or exported graph (.onnx). [default: --variant]"),
    click.option("--variant", type=click.Choice(VARIANTS), default=None, help="Model variant. [default: base]"),
    click.option("--iters", type=click.IntRange(1, MAX_IR_ITERS), default=None,
                 help=f"IR iterations (ir variant only; 1 to {MAX_IR_ITERS}, default 4)."),
    backend_option(),
    precision_option("Compute precision (fp32 / fp16 accepted for f32 / f16); auto = f32 on every backend "
                     "(bf16 is opt-in: faster on AMX / AVX512-BF16 CPUs, outside the 0.02 px contract)."),
    device_option(),
    click.option("--threads", type=click.IntRange(min=1), default=None,
                 help="Intra-op CPU threads of the backend (every backend). [default: OMP_NUM_THREADS if set, else "
                      "the runtime's own: one per core]"),
    click.option("--random-weights", is_flag=True, help="Use an UNTRAINED random model (testing only)."),
], _spec)


def _style(cmap: str, vmin: float | None, vmax: float | None, colorbar: bool, panel: bool, fx: float | None,
           baseline: float | None) -> Style:
    """The picture options as a checked `Style`: a known colour map, two different bounds, fx with baseline."""
    if cmap.lower() not in COLORMAPS:
        raise click.ClickException(f"unknown colour map {cmap!r}; choose one of {', '.join(sorted(COLORMAPS))}")
    if vmin is not None and vmax is not None and vmin >= vmax:
        raise click.UsageError(f"--vmin {vmin:g} must be below --vmax {vmax:g}")
    if (fx is None) != (baseline is None):
        raise click.UsageError("give --fx and --baseline together (focal length in px, baseline in m)")
    return Style(cmap, vmin, vmax, colorbar, panel, fx, baseline)


picture_options = folded("style", [
    click.option("--cmap", default="turbo", show_default=True, help="Colour map of the disparity image."),
    click.option("--vmin", type=float, default=None,
                 help="Disparity (px) of the first colour. [default: 1st percentile]"),
    click.option("--vmax", type=float, default=None,
                 help="Disparity (px) of the last colour. [default: 99th percentile]"),
    click.option("--colorbar", is_flag=True,
                 help="Add a labelled colour bar (px; metres with --calib, or --fx and --baseline)."),
    click.option("--panel", is_flag=True,
                 help="Write a report panel: left image, disparity and confidence with colour bars (+ depth with "
                      "--calib or --fx)."),
    click.option("--fx", type=click.FloatRange(min=0, min_open=True), default=None,
                 help="Focal length in pixels of a rectified pair (with --baseline): label the colour bar and the "
                      "panel in metres, and give --depth / --ply without --calib."),
    click.option("--baseline", type=click.FloatRange(min=0, min_open=True), default=None,
                 help="Camera baseline in metres (with --fx)."),
], _style)


def _sizing(scale: float | None, max_side: int | None, max_disparity: float | None, swap: bool) -> dict[str, Any]:
    if scale is not None and max_side is not None:
        raise click.UsageError("give either --scale or --max-side, not both")
    if scale is not None and max_disparity is not None:
        raise click.UsageError("--max-disparity picks the scale: give either --scale or --max-disparity")
    return {"scale": scale, "max_side": max_side, "max_disparity": max_disparity, "swap": swap}


sizing_options = folded("sizing", [
    click.option("--scale", type=click.FloatRange(min=0, min_open=True), default=None,
                 help="Resize the pair by this factor for the network (e.g. 0.5); outputs keep the input size."),
    click.option("--max-side", type=click.IntRange(min=1), default=None,
                 help="Shrink the pair so its longest side is at most this many pixels."),
    click.option("--max-disparity", type=click.FloatRange(min=0, min_open=True), default=None, metavar="PX",
                 help="The largest disparity expected (input px): the pair is shrunk until it fits the network's "
                      "range (192 px at full size); with --max-side the smaller of the two."),
    click.option("--swap", is_flag=True,
                 help="The pair was given right view first: exchange the views (a low-confidence result checks both "
                      "orders and warns when they look swapped)."),
], _sizing)
