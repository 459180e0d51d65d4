"""What the commands share: the options read from the backend table and the precision vocabulary,
the stderr channel for the SDK's warnings and progress log, size and file options, tables and JSON."""
from __future__ import annotations

import contextlib
import json
import logging
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import click

from ..backends import registry
from ..core.precision import ALIASES, PRECISIONS


class PrecisionChoice(click.Choice):
    """A precision in the SDK's spelling; fp32 / fp16 / bfloat16 ... are accepted and converted."""

    def __init__(self, choices: tuple[str, ...] = PRECISIONS) -> None:
        super().__init__(choices)

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        if isinstance(value, str):
            value = ALIASES.get(value.lower(), value)
        return super().convert(value, param, ctx)


def precision_option(help: str, choices: tuple[str, ...] = PRECISIONS) -> Callable[[Any], Any]:
    """``--precision`` (aliases accepted, one spelling passed on)."""
    return click.option("--precision", type=PrecisionChoice(choices), default="auto", show_default=True,
                        help=help)


def backend_option(*, default: str = registry.AUTO, extra: tuple[str, ...] = ()) -> Callable[[Any], Any]:
    """``--backend``: the choices and the help come from `litematch_sdk.backends.registry`."""
    return click.option("--backend", type=click.Choice([*registry.choices(), *extra]), default=default,
                        show_default=True, help=registry.help_text())


def device_option() -> Callable[[Any], Any]:
    """``--device``: every device kind some backend runs on."""
    return click.option("--device", type=click.Choice(registry.devices()), default="cpu", show_default=True)


USER_ERRORS = (ValueError, OSError)          # the SDK's input and weights errors are ValueErrors


@contextlib.contextmanager
def messages_to_stderr() -> Iterator[None]:
    """Warnings (random weights, provider fallback) as ``warning:`` lines and the SDK's progress
    log (the one-time ONNX export of a checkpoint) as ``note:`` lines, on stderr."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("note: %(message)s"))
    log = logging.getLogger("litematch_sdk")
    level = log.level
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = lambda message, *_, **__: click.echo(f"warning: {message}", err=True)
            yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def check_outputs(targets: list[tuple[Path, str]], inputs: list[Path], out_dir: Path | None = None) -> None:
    """Refuse, before the model runs, outputs that collide, replace an input (or, for a batch in
    `out_dir`, an image in an input folder) or cannot be written (`litematch_sdk.io.targets`)."""
    from ..io.targets import check_output_dir, check_targets

    try:
        if out_dir is not None:
            check_output_dir(out_dir)
        check_targets(targets, inputs, protect_folders=out_dir is not None)
    except ValueError as e:
        raise click.ClickException(str(e)) from None


def labelled(targets: Any, labels: tuple[str, ...]) -> list[tuple[Path, str]]:
    files = (targets.color, targets.raw, targets.confidence, targets.depth, targets.ply)
    return [(p, label) for p, label in zip(files, labels) if p is not None]


class SizeParam(click.ParamType):
    """``HxW`` (or, with ``many``, a comma-separated list of them) -> (H, W) tuple(s)."""

    name = "HxW"

    def __init__(self, many: bool = False) -> None:
        self.many = many
        if many:
            self.name = "HxW,HxW,..."

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        try:
            from ..evaluation.latency import parse_size

            return tuple(parse_size(v) for v in value.split(",")) if self.many else parse_size(value)
        except ValueError as e:
            self.fail(str(e), param, ctx)


def format_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A left-aligned first column and right-aligned numbers; floats with 2 decimals, None as '-'."""
    def cell(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v)
    text = [[str(h) for h in header]] + [[cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in text) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
             for r in text]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def check_output_file(path: str | None, option: str) -> None:
    """Refuse an output file that cannot be written, before the work that fills it."""
    from ..io.targets import check_writable

    if path is not None:
        try:
            check_writable(Path(path), option)
        except ValueError as e:
            raise click.ClickException(str(e)) from None


def write_json(path: str, data: Any) -> None:
    """Atomically write `data` as indented JSON (non-JSON values such as paths as strings)."""
    from ..io import atomic_write

    text = json.dumps(data, indent=2, default=str) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
