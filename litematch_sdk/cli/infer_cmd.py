"""`litematch infer`: disparity for one stereo pair or a batch of pairs.

One pair:  ``litematch infer LEFT RIGHT -o OUT.png [--raw OUT.pfm] [--confidence CONF.png]``
Batch:     ``litematch infer --left-dir L --right-dir R -o OUTDIR`` (pairs share a file name) or
           ``litematch infer --left-glob 'l/*.png' --right-glob 'r/*.png' -o OUTDIR`` (sorted, zipped).

In batch mode each pair writes ``OUTDIR/<left stem>.png`` (coloured disparity), and ``--raw`` /
``--confidence`` take only an extension (e.g. ``--raw .pfm``) and write ``<stem>_disp.<ext>`` /
``<stem>_conf.<ext>``. A failing pair is reported and skipped; the exit code is then 1.
"""
from __future__ import annotations

import contextlib
import glob
import logging
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from ..config import VARIANTS
from ..io import DISPARITY_EXTENSIONS, SAVE_FORMATS, load_image, save_image
from ..matcher import BACKENDS, StereoMatcher, StereoResult
from ..viz import COLORMAPS, side_by_side

#: Extensions taken as images when pairing the files of --left-dir and --right-dir.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
USER_ERRORS = (ValueError, OSError)          # the SDK's input and weights errors are ValueErrors


@dataclass(frozen=True)
class Targets:
    """The files one pair writes: coloured disparity (or panel), and optionally raw and confidence."""

    color: Path
    raw: Path | None = None
    confidence: Path | None = None


def _check_suffix(path: Path, allowed: Any, option: str) -> None:
    if path.suffix.lower() not in allowed:
        raise click.ClickException(f"{option} {path}: unsupported extension {path.suffix or '(none)'!r}; "
                                   f"use one of {', '.join(allowed)}")


def _write(result: StereoResult, left: Path, targets: Targets, cmap: str, panel: bool) -> list[Path]:
    """Render everything first, then write each file atomically; returns the paths written."""
    colored = result.colorize(cmap)
    if panel:
        colored = side_by_side(load_image(left), colored)
    written = []
    if targets.raw is not None:
        written.append(result.save(targets.raw, kind="raw"))
    if targets.confidence is not None:
        written.append(result.save(targets.confidence, kind="confidence"))
    written.append(save_image(targets.color, colored))
    return written


def _batch_suffix(value: str | None, allowed: Any, option: str) -> str | None:
    if value is None:
        return None
    suffix = value if value.startswith(".") else f".{value}"
    if "/" in suffix or suffix.lower() not in allowed:
        raise click.ClickException(f"in batch mode {option} takes only an extension, one of {', '.join(allowed)}; "
                                   f"got {value!r}")
    return suffix


def _dir_pairs(left_dir: Path, right_dir: Path) -> tuple[list[tuple[Path, Path]], list[str]]:
    """Pairs of same-named images, and a message for each name found in only one directory."""
    def images(d: Path) -> dict[str, Path]:
        if not d.is_dir():
            raise click.ClickException(f"directory not found: {d}")
        return {p.name: p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}

    lefts, rights = images(left_dir), images(right_dir)
    if not lefts and not rights:
        raise click.ClickException(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {left_dir} or {right_dir}")
    pairs = [(lefts[n], rights[n]) for n in sorted(lefts.keys() & rights.keys())]
    orphans = [f"{d / n}: no file of that name in {other}"
               for names, d, other in ((lefts, left_dir, right_dir), (rights, right_dir, left_dir))
               for n in sorted(names.keys() - (lefts.keys() & rights.keys()))]
    return pairs, orphans


def _glob_pairs(left_glob: str, right_glob: str) -> list[tuple[Path, Path]]:
    lefts, rights = ([Path(p) for p in sorted(glob.glob(g, recursive=True)) if Path(p).is_file()]
                     for g in (left_glob, right_glob))
    if not lefts:
        raise click.ClickException(f"--left-glob {left_glob!r} matched no files")
    if len(lefts) != len(rights):
        raise click.ClickException(f"--left-glob matched {len(lefts)} files but --right-glob matched "
                                   f"{len(rights)}; the patterns must select the same number of images")
    return list(zip(lefts, rights))


@contextlib.contextmanager
def _messages_to_stderr() -> Iterator[None]:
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


def _pair_targets(output: Path, raw: str | None, confidence: str | None) -> Targets:
    targets = Targets(output, raw and Path(raw), confidence and Path(confidence))
    _check_suffix(targets.color, SAVE_FORMATS, "-o")
    if targets.raw is not None:
        _check_suffix(targets.raw, DISPARITY_EXTENSIONS, "--raw")
    if targets.confidence is not None:
        _check_suffix(targets.confidence, SAVE_FORMATS, "--confidence")
    return targets


def _run_batch(matcher: StereoMatcher, pairs: list[tuple[Path, Path]], failures: list[str], out_dir: Path,
               raw: str | None, conf: str | None, predict_kw: dict[str, Any], cmap: str, panel: bool) -> None:
    stems = [left.stem for left, _ in pairs]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise click.ClickException(f"several left images are named {', '.join(dupes)}; their outputs in "
                                   f"{out_dir} would overwrite each other: rename them or run them separately")
    for msg in failures:
        click.echo(f"failed: {msg}", err=True)
    total, done = len(pairs) + len(failures), 0
    with click.progressbar(pairs, label="infer", file=sys.stderr) as bar:
        for left, right in bar:
            name = left.stem
            targets = Targets(out_dir / f"{name}.png", raw and out_dir / f"{name}_disp{raw}",
                              conf and out_dir / f"{name}_conf{conf}")
            try:
                _write(matcher.predict(left, right, **predict_kw), left, targets, cmap, panel)
                done += 1
            except USER_ERRORS as e:
                failures.append(f"{left} / {right}: {e}")
                click.echo(f"\nfailed: {left} / {right}: {e}", err=True)
    click.echo(f"wrote {done} of {total} results to {out_dir}")
    if failures:
        raise click.ClickException(f"{len(failures)} of {total} pairs failed")


def _mode(left: Path | None, right: Path | None, dirs: tuple[Any, Any], globs: tuple[Any, Any]) -> str:
    given = {"pair": (left, right), "dirs": dirs, "globs": globs}
    full = [k for k, v in given.items() if all(x is not None for x in v)]
    partial = [k for k, v in given.items() if any(x is not None for x in v) and k not in full]
    if len(full) != 1 or partial:
        raise click.UsageError("give either LEFT RIGHT, or --left-dir and --right-dir, or --left-glob and "
                               "--right-glob (exactly one of these)")
    return full[0]


@click.command("infer")
@click.argument("left", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.argument("right", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Coloured disparity image (one pair) or output directory (batch).")
@click.option("--model", default=None,
              help="Manifest name or alias, checkpoint (.pt) or exported graph (.onnx). [default: --variant]")
@click.option("--variant", type=click.Choice(VARIANTS), default=None, help="Model variant. [default: base]")
@click.option("--iters", type=click.IntRange(min=1), default=None, help="IR iterations (ir variant only).")
@click.option("--backend", type=click.Choice(BACKENDS), default="auto", show_default=True)
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--cmap", default="turbo", show_default=True, help="Colour map of the disparity image.")
@click.option("--raw", default=None, help="Also write raw disparity: .pfm, .npy or .png (KITTI 16-bit).")
@click.option("--confidence", default=None, help="Also write the confidence as an 8-bit grey image.")
@click.option("--scale", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Resize the pair by this factor for the network (e.g. 0.5); outputs keep the input size.")
@click.option("--max-side", type=click.IntRange(min=1), default=None,
              help="Shrink the pair so its longest side is at most this many pixels.")
@click.option("--random-weights", is_flag=True, help="Use an UNTRAINED random model (testing only).")
@click.option("--panel", is_flag=True, help="Write the left image and the coloured disparity side by side.")
@click.option("--left-dir", type=click.Path(file_okay=False, path_type=Path), default=None)
@click.option("--right-dir", type=click.Path(file_okay=False, path_type=Path), default=None)
@click.option("--left-glob", default=None,
              help="Batch: pattern of left images (sorted, zipped with --right-glob).")
@click.option("--right-glob", default=None)
def command(left: Path | None, right: Path | None, output: Path, model: str | None, variant: str | None,
            iters: int | None, backend: str, device: str, cmap: str, raw: str | None, confidence: str | None,
            scale: float | None, max_side: int | None, random_weights: bool, panel: bool,
            left_dir: Path | None, right_dir: Path | None, left_glob: str | None, right_glob: str | None) -> None:
    """Predict disparity for LEFT RIGHT, or for a batch of pairs (--left-dir/--right-dir or globs)."""
    mode = _mode(left, right, (left_dir, right_dir), (left_glob, right_glob))
    if cmap.lower() not in COLORMAPS:
        raise click.ClickException(f"unknown colour map {cmap!r}; choose one of {', '.join(sorted(COLORMAPS))}")
    if scale is not None and max_side is not None:
        raise click.UsageError("give either --scale or --max-side, not both")
    if mode == "pair":
        targets = _pair_targets(output, raw, confidence)
    else:
        suffixes = (_batch_suffix(raw, DISPARITY_EXTENSIONS, "--raw"),
                    _batch_suffix(confidence, tuple(SAVE_FORMATS), "--confidence"))
        pairs, orphans = (_dir_pairs(left_dir, right_dir) if mode == "dirs"
                          else (_glob_pairs(left_glob, right_glob), []))
    predict_kw = {"scale": scale, "max_side": max_side}
    with _messages_to_stderr():
        try:
            matcher = StereoMatcher(model or variant or "base", backend=backend, device=device, variant=variant,
                                    iters=iters, random_init=random_weights)
            if mode != "pair":
                return _run_batch(matcher, pairs, orphans, output, *suffixes, predict_kw, cmap, panel)
            for path in _write(matcher.predict(left, right, **predict_kw), left, targets, cmap, panel):
                click.echo(f"wrote {path}")
        except USER_ERRORS as e:
            raise click.ClickException(str(e)) from None
