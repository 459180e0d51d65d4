"""`litematch infer LEFT RIGHT -o OUT.png`: one pair, its files named by the options."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ..geometry.depth_limits import depth_note, kept_range
from ..io import DISPARITY_EXTENSIONS, SAVE_FORMATS
from ..runtime.matcher import MatcherSpec
from ..runtime.options import PredictOptions
from ..runtime.result_files import Targets, write_outputs
from .common import USER_ERRORS, check_outputs, labelled, messages_to_stderr
from .depth_outputs import MetricOutputs


def _check_suffix(path: Path, allowed: Any, option: str) -> None:
    if path.suffix.lower() not in allowed:
        raise click.ClickException(f"{option} {path}: unsupported extension {path.suffix or '(none)'!r}; "
                                   f"use one of {', '.join(allowed)}")


def pair_targets(output: Path, raw: str | None, confidence: str | None, metric: MetricOutputs) -> Targets:
    """The files of one pair, their extensions checked."""
    targets = Targets(output, raw and Path(raw), confidence and Path(confidence), metric.depth and Path(metric.depth),
                      metric.ply and Path(metric.ply))
    _check_suffix(targets.color, SAVE_FORMATS, "-o")
    if targets.raw is not None:
        _check_suffix(targets.raw, DISPARITY_EXTENSIONS, "--raw")
    if targets.confidence is not None:
        _check_suffix(targets.confidence, SAVE_FORMATS, "--confidence")
    return targets


def run_pair(left: Path, right: Path, output: Path, raw: str | None, confidence: str | None, metric: MetricOutputs,
             spec: MatcherSpec, options: PredictOptions) -> None:
    """Check every output first, then predict the pair and write its files."""
    targets = pair_targets(output, raw, confidence, metric)
    check_outputs(labelled(targets, ("-o", "--raw", "--confidence", "--depth", "--ply")), [left, right])
    with messages_to_stderr():
        try:
            matcher = spec.build()
            result = matcher.predict(left, right, options)
            for path in write_outputs(result, left, targets, options.style, kept_range(result, options.depth_range)):
                click.echo(f"wrote {path}")
            if "depth_limits" in result.metadata and (targets.depth or targets.ply):
                click.echo(depth_note(result.metadata["depth_limits"]), err=True)
        except USER_ERRORS as e:
            raise click.ClickException(str(e)) from None
