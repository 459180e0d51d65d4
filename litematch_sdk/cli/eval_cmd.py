"""`litematch eval`: accuracy (EPE, D1, Bad-X) and timing on a dataset, optionally beside SGBM."""
from __future__ import annotations

import shlex
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from ..evaluation.evaluate import EvalReport, evaluate
from ..evaluation.metrics import DEFAULT_AGGREGATE
from ..runtime.options import PredictOptions
from .common import SizeParam, backend_option, check_output_file, format_table, precision_option, write_json

DATASETS = ("synthetic", "folder", "sceneflow", "kitti2012", "kitti2015", "middlebury", "eth3d", "drivingstereo")
SYNTHETIC_DEFAULTS = {"size": (256, 512), "pairs": 16}
TABLE_COLUMNS = (("EPE", "epe"), ("D1 %", "d1"), ("Bad-1 %", "bad1"), ("Bad-2 %", "bad2"), ("Bad-3 %", "bad3"))


def _format_value(value: Any) -> str:
    return "x".join(map(str, value)) if isinstance(value, tuple) else str(value)


def command_line(ctx: click.Context) -> str:
    """The invocation with every option spelled out (defaults resolved), so the run can be repeated."""
    parts = ["litematch", str(ctx.info_name)]
    for p in ctx.command.params:
        value = ctx.params.get(p.name)
        if not isinstance(p, click.Option) or value is None or value is False:
            continue
        parts += [p.opts[0]] if p.is_flag else [p.opts[0], _format_value(value)]
    return shlex.join(parts)


def _samples(dataset: str, root: str | None, size: tuple[int, int] | None, pairs: int | None) -> Sequence[Any]:
    if dataset == "synthetic":
        from ..data.synthetic import heldout_set

        if root is not None:
            raise click.ClickException("--root does not apply to --dataset synthetic (it is generated); drop --root")
        h, w = size or SYNTHETIC_DEFAULTS["size"]
        return heldout_set(pairs or SYNTHETIC_DEFAULTS["pairs"], h, w)
    if size is not None or pairs is not None:
        raise click.ClickException(f"--size and --pairs apply only to --dataset synthetic; {dataset} pairs come "
                                   "from its files (use --limit N to evaluate fewer)")
    if root is None:
        raise click.ClickException(f"--dataset {dataset} needs --root PATH, the directory the dataset was extracted to")
    from ..data.datasets import open_dataset

    try:
        return open_dataset(dataset, root)
    except ValueError as e:
        raise click.ClickException(str(e)) from None


def _matcher(model: str, backend: str, precision: str, iters: int | None, random_weights: bool) -> Any:
    from ..runtime.matcher import MatcherSpec

    try:
        return MatcherSpec(model, backend=backend, precision=precision, iters=iters, random_init=random_weights).build()
    except ValueError as e:
        raise click.ClickException(str(e)) from None


def _run(method: Any, samples: Sequence[Any], limit: int | None, label: str) -> EvalReport:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)      # the untrained warning is in the table label
            return evaluate(method, samples, progress=True, limit=limit, label=label)
    except ValueError as e:
        raise click.ClickException(f"{label}: {e}") from None


def _tables(reports: dict[str, EvalReport]) -> str:
    regions = next(iter(reports.values())).regions
    header = ("method", *(c for c, _ in TABLE_COLUMNS), "ms/pair")
    out = []
    for region in regions:
        rows = [(name, *(r.metrics(region)[k] for _, k in TABLE_COLUMNS), r.ms_per_pair) for name, r in reports.items()]
        title = "all valid pixels" if region == "all" else "non-occluded valid pixels"
        out.append(f"{title}:\n{format_table(header, rows)}")
    n = len(next(iter(reports.values())).images)
    out.append(f"{n} pairs; EPE in px, D1 (>3 px and >5 %) and Bad-X (>X px) in %, {DEFAULT_AGGREGATE}-wise mean "
               "over pairs (the JSON also has pixel-weighted aggregates); ms/pair = median wall time of predict")
    return "\n\n".join(out)


def _dataset_and_root(data: str | None, dataset: str | None, root: str | None) -> tuple[str, str | None]:
    """--data NAME:PATH (as `litematch train` takes it) or --dataset NAME --root PATH."""
    if data is None:
        if dataset is None:
            raise click.UsageError("give --data NAME:PATH (e.g. folder:my_pairs, or synthetic) or --dataset NAME "
                                   "[--root PATH]")
        return dataset, root
    if dataset is not None or root is not None:
        raise click.UsageError("--data NAME:PATH names the dataset and its folder: drop --dataset / --root")
    name, _, path = data.partition(":")
    if name not in DATASETS:
        raise click.UsageError(f"--data {data!r}: unknown dataset {name!r}; choose one of {', '.join(DATASETS)}")
    if path and not Path(path).is_dir():
        raise click.UsageError(f"--data {data!r}: {path} is not a directory")
    return name, path or None


@click.command("eval")
@click.option("--data", default=None, metavar="NAME:PATH",
              help="The dataset and its folder, as `litematch train --data` takes them: folder:PATH (your own "
                   "left/ right/ disp/ pairs, docs/training.md), kitti2015:PATH, ..., or synthetic.")
@click.option("--dataset", type=click.Choice(DATASETS), default=None, help="The dataset (with --root).")
@click.option("--root", type=click.Path(exists=True, file_okay=False), default=None, help="Dataset directory.")
@click.option("--model", default="base", show_default=True, help="Manifest name, .pt checkpoint or .onnx graph.")
@backend_option()
@precision_option("Compute precision (fp32 / fp16 accepted for f32 / f16); auto = f32 on every backend "
                  "(bf16 is opt-in: faster on AMX / AVX512-BF16 CPUs, outside the 0.02 px contract).")
@click.option("--iters", type=int, default=None, help="IR iterations (ir models only).")
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Evaluate only the first N pairs.")
@click.option("--size", type=SizeParam(), default=None, help="Synthetic pair size [default: 256x512].")
@click.option("--pairs", type=click.IntRange(min=1), default=None, help="Synthetic pair count [default: 16].")
@click.option("--scale", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Run the network at this multiple of each pair's size (PredictOptions.scale); disparities "
                   "are read back at the pair's size. SGBM always runs at the pair's size.")
@click.option("--local-search/--no-local-search", default=False, show_default=True,
              help="Refine the network's disparity by the full-resolution census local search "
                   "(PredictOptions.local_search).")
@click.option("--baseline", type=click.Choice(["sgbm"]), default=None, help="Also evaluate OpenCV StereoSGBM.")
@click.option("--random-weights", is_flag=True, help="Untrained model (pipeline checks only; numbers are meaningless).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None,
              help="Write per-image and aggregate metrics as JSON.")
@click.pass_context
def command(ctx: click.Context, data: str | None, dataset: str | None, root: str | None, model: str, backend: str,
            precision: str, iters: int | None, limit: int | None, size: tuple[int, int] | None, pairs: int | None,
            scale: float | None, local_search: bool, baseline: str | None, random_weights: bool,
            json_out: str | None) -> None:
    """Evaluate a LiteMatch model (and optionally SGBM) on a dataset: EPE, D1, Bad-X and ms/pair."""
    check_output_file(json_out, "--json")
    dataset, root = _dataset_and_root(data, dataset, root)
    samples = _samples(dataset, root, size, pairs)
    matcher = _matcher(model, backend, precision, iters, random_weights)
    options = PredictOptions(scale=scale, local_search=local_search)
    label = (f"LiteMatch {matcher.info['model']}" + (f" at scale {scale:g}" if scale is not None else "")
             + (" + local search" if local_search else "")
             + (" (random weights)" if random_weights else ""))
    methods = {"model": (label, lambda left, right: matcher.predict(left, right, options))}
    if baseline == "sgbm":
        from ..evaluation.baselines import sgbm_disparity

        methods["sgbm"] = ("SGBM", sgbm_disparity)
    reports = {key: _run(fn, samples, limit, label) for key, (label, fn) in methods.items()}
    click.echo(_tables({methods[key][0]: r for key, r in reports.items()}))
    if json_out is not None:
        write_json(json_out, {
            "command": command_line(ctx), "dataset": dataset, "root": root, "pairs": len(reports["model"].images),
            "size": _format_value(size or SYNTHETIC_DEFAULTS["size"]) if dataset == "synthetic" else None,
            "model": matcher.info["model"], "weights_sha256": matcher.info["weights_sha256"],
            "random_weights": random_weights, "scale": scale, "local_search": local_search, "matcher": matcher.info,
            "default_aggregate": DEFAULT_AGGREGATE,
            "results": {key: r.to_dict() for key, r in reports.items()}})
        click.echo(f"wrote {json_out}")
