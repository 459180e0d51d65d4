"""`litematch infer --left-dir/--right-dir | --left-glob/--right-glob | --manifest -o OUTDIR`: a batch
of pairs on this machine, or with ``--ray`` on a Ray cluster (`litematch_sdk.cli.infer_ray`)."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from ..geometry.depth_limits import kept_range
from ..io import DISPARITY_EXTENSIONS, SAVE_FORMATS
from ..io.pairing import Pair, check_names, dir_pairs, glob_pairs, read_manifest
from ..runtime.matcher import MatcherSpec, StereoMatcher
from ..runtime.options import PredictOptions
from ..runtime.result_files import batch_suffix, batch_targets, write_outputs
from .common import USER_ERRORS, check_outputs, labelled, messages_to_stderr
from .depth_outputs import MetricOutputs


def _batch_suffix(value: str | None, allowed: Any, option: str) -> str | None:
    try:
        return batch_suffix(value, allowed, option)
    except ValueError as e:
        raise click.ClickException(str(e)) from None


def _batch_pairs(mode: str, dirs: tuple[Any, Any], globs: tuple[Any, Any],
                 manifest: Path | None) -> tuple[list[Pair], list[str]]:
    """The pairs of a batch, and a message for each image that has no partner."""
    try:
        if mode == "dirs":
            return dir_pairs(*dirs)
        return glob_pairs(*globs) if mode == "globs" else (read_manifest(manifest), [])
    except ValueError as e:
        raise click.ClickException(str(e)) from None


def _run_local(matcher: StereoMatcher, pairs: list[Pair], failures: list[str], out_dir: Path,
               suffixes: tuple[Any, ...], options: PredictOptions) -> None:
    for msg in failures:
        click.echo(f"failed: {msg}", err=True)
    total, done = len(pairs) + len(failures), 0
    # the bar only on a terminal: piped, click prints its label alone, a stray "infer" line on stderr
    tty = sys.stderr.isatty()
    below_bar = "\n" if tty else ""
    with click.progressbar(pairs, label="infer", file=sys.stderr, hidden=not tty) as bar:
        for pair in bar:
            left, right = pair.left, pair.right
            try:
                result = matcher.predict(left, right, options)
                write_outputs(result, left, batch_targets(out_dir, pair.name, *suffixes), options.style,
                              kept_range(result, options.depth_range))
                done += 1
            except (*USER_ERRORS, MemoryError) as e:
                why = e if not isinstance(e, MemoryError) else "out of memory: run it smaller with --max-side"
                failures.append(f"{left} / {right}: {why}")
                click.echo(f"{below_bar}failed: {left} / {right}: {why}", err=True)
    click.echo(f"wrote {done} of {total} results to {out_dir}")
    if failures:
        raise click.ClickException(f"{len(failures)} of {total} pairs failed")


def run_batch(mode: str, output: Path, raw: str | None, confidence: str | None, metric: MetricOutputs,
              sources: dict[str, Any], spec: MatcherSpec, options: PredictOptions, ray: dict[str, Any] | None) -> None:
    """Pair the inputs, check every output before the model runs, then predict here or on Ray
    (`ray`: address, workers, cpus_per_worker, random_weights)."""
    suffixes = (_batch_suffix(raw, DISPARITY_EXTENSIONS, "--raw"),
                _batch_suffix(confidence, tuple(SAVE_FORMATS), "--confidence"),
                metric.depth, metric.ply is not None)
    pairs, orphans = _batch_pairs(mode, sources["dirs"], sources["globs"], sources["manifest"])
    try:
        check_names(pairs, output)
    except ValueError as e:
        raise click.ClickException(str(e)) from None
    check_outputs([t for p in pairs for t in labelled(batch_targets(output, p.name, *suffixes),
                                                      (f"the output of {p.left}",) * 5)],
                  [f for p in pairs for f in (p.left, p.right)], output)
    if ray is not None:
        from ..ray_inference import BatchSpec
        from .infer_ray import run_on_ray

        batch = BatchSpec(output, *suffixes[:2], depth=suffixes[2], ply=suffixes[3], options=options)
        return run_on_ray(pairs, orphans, batch, matcher=spec, **ray)
    with messages_to_stderr():
        try:
            return _run_local(spec.build(), pairs, orphans, output, suffixes, options)
        except USER_ERRORS as e:
            raise click.ClickException(str(e)) from None
