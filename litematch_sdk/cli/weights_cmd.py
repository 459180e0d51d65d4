"""`litematch weights`: list, verify, fetch and register checkpoints of the weights manifest and
their exported graphs. Everything but `add` and `add-graph` works without torch."""
from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click

from ..core.config import VARIANTS, LiteMatchConfig
from ..core.extras import is_missing
from ..data.provenance import lineage
from ..weights import (
    WeightsError,
    add_entry,
    add_graph,
    fetch_graph,
    find_entry,
    graph_file,
    list_entries,
    local_path,
    metrics_from_eval,
    resolve,
    sha256_file,
    verify_file,
)
from ..weights.manifest import param_count
from .weights_import import compose_cmd, config_option, import_cmd, read_config_file


@contextlib.contextmanager
def _user_errors() -> Iterator[None]:
    try:
        yield
    except WeightsError as e:
        raise click.ClickException(str(e)) from None


def _params(entry: dict[str, Any]) -> int | None:
    """Parameter count of an entry's model: the one its manifest records (``params``, written by
    `weights add`), else counted from its config on torch's meta device; None when the entry
    records none and torch is absent (an entry registered before ``params`` existed, on a light install)."""
    if entry.get("params") is not None:
        return int(entry["params"])
    try:
        return param_count(LiteMatchConfig.from_dict(entry["config"]))
    except ImportError as e:
        if is_missing(e):
            return None
        raise


#: Metrics `weights list` shows per set (the JSON has them all).
LISTED_METRICS = ("epe", "d1")


def _metrics_text(metrics: dict[str, dict[str, Any]]) -> str:
    return "; ".join(f"{name}: " + " ".join(f"{k}={m[k]:g}" for k in LISTED_METRICS if k in m)
                     for name, m in metrics.items()) or "-"


def _read_report(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise WeightsError(f"cannot read it as an evaluation report ({e}); write one with "
                           "`litematch eval ... --json OUT.json`") from None


def _row(entry: dict[str, Any]) -> dict[str, Any]:
    local = local_path(entry)
    record = graph_file(entry)
    graph = None if record is None else local_path(record)
    return {**entry, "params": _params(entry), "present": local is not None,
            "local_path": None if local is None else str(local), "graph_present": graph is not None,
            "graph_local_path": None if graph is None else str(graph)}


def _graph_text(row: dict[str, Any]) -> str:
    """The GRAPH column: the graph's precision, "(absent)" when listed but not here, "-" when none."""
    if row.get("graph") is None:
        return "-"
    return row["graph"]["precision"] + ("" if row["graph_present"] else " (absent)")


@click.group("weights")
def command() -> None:
    """List, verify, fetch and register LiteMatch checkpoints and their exported graphs."""


@command.command("list")
@click.option("--json", "as_json", is_flag=True, help="Print the entries as JSON.")
def list_cmd(as_json: bool) -> None:
    """Show every checkpoint of the shipped and the user manifest.

    HISTORY counts the distinct training runs in an entry's provenance (both parents of a composed
    file included) and their steps; CARD is its model card (a path from the repository root: how it
    was trained and what it measures); --json has the whole record."""
    with _user_errors():
        rows = [_row(e) for e in list_entries()]
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    if not rows:
        click.echo("no checkpoints registered; add one with `litematch weights add FILE --name N --variant V`")
        return
    header = ("NAME", "ALIASES", "VARIANT", "PARAMS", "SIZE", "SHA256", "PRESENT", "GRAPH", "HISTORY", "CARD",
              "METRICS")
    table = [header] + [(r["name"], ",".join(r["aliases"]) or "-", r["variant"],
                         "-" if r["params"] is None else f"{r['params'] / 1e6:.2f}M",
                         f"{r['size_bytes'] / 1e6:.1f} MB", r["sha256"][:12], "yes" if r["present"] else "no",
                         _graph_text(r), lineage(r["provenance"]), r.get("card") or "-", _metrics_text(r["metrics"]))
                        for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    for row in table:
        click.echo("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())


@command.command("verify")
@click.argument("name", required=False)
def verify_cmd(name: str | None) -> None:
    """Check size and sha256 of local checkpoint and exported graph files (all, or NAME's); exit 1
    on any mismatch.

    Files not on this machine are reported and skipped, unless NAME asks for them.
    """
    with _user_errors():
        entries = [find_entry(name)] if name else list_entries()
    files = [(e["name"], e) for e in entries]
    files += [(f"{e['name']} graph", record) for e in entries if (record := graph_file(e)) is not None]
    bad = 0
    for label, record in files:
        local = local_path(record)
        if local is None:
            bad += bool(name)
            click.echo(f"{label}: not present (get it with `litematch weights fetch {record['name']}`)")
            continue
        try:
            verify_file(local, record)
            click.echo(f"{label}: ok ({local})")
        except WeightsError as e:
            bad += 1
            click.echo(f"{label}: FAILED: {e}")
    if bad:
        raise click.ClickException(f"{bad} of {len(files)} file(s) failed verification")


@command.command("fetch")
@click.argument("name")
def fetch_cmd(name: str) -> None:
    """Download NAME's checkpoint, and its exported graph if it lists one, into the cache (unless
    already here) and print their verified paths."""
    with _user_errors():
        click.echo(resolve(name))
        entry = find_entry(name)
        if entry.get("graph") is not None:
            click.echo(fetch_graph(entry))


@command.command("add")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--name", required=True, help="Name of the new entry.")
@click.option("--variant", required=True, type=click.Choice(VARIANTS), help="Variant the checkpoint must be.")
@click.option("--alias", "aliases", multiple=True, help="Another name for it (repeatable).")
@click.option("--url", "urls", multiple=True, help="Download URL (repeatable).")
@click.option("--license", "license_", default="unspecified", show_default=True, help="License of the weights.")
@click.option("--manifest-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write the entry here instead of the user manifest (e.g. weights_manifest/ for a release).")
@click.option("--metrics", "metrics_files", multiple=True, type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="A `litematch eval --json` report of this checkpoint to record (repeatable).")
@click.option("--force", is_flag=True, help="Overwrite an existing entry of the same name.")
@config_option
def add_cmd(file: Path, name: str, variant: str, aliases: tuple[str, ...], urls: tuple[str, ...],
            license_: str, manifest_dir: Path | None, metrics_files: tuple[Path, ...], force: bool,
            config_file: Path | None) -> None:
    """Register checkpoint FILE under --name, checking it is a --variant checkpoint.

    Provenance comes from the checkpoint (the trainer records data, steps, hardware and the
    command); metrics only from evaluation reports you pass with --metrics. A bare state dict
    (torch.save(model.state_dict())) is imported with its names as they are (`weights import`
    without renames; --config when its model is not the variant's paper size).
    """
    from ..weights.importing import import_weights, is_litematch_checkpoint

    with _user_errors():
        if not is_litematch_checkpoint(file):
            if metrics_files or urls:
                raise WeightsError("--metrics and --url need a LiteMatch checkpoint: register the state dict first, "
                                   "then evaluate the registered name and add it again with --force")
            dest = import_weights(file, name=name, variant=variant, config=read_config_file(config_file),
                                  aliases=aliases, license=license_, manifest_dir=manifest_dir, replace=force)
            click.echo(f"registered {name!r} (imported from a state dict): {dest}")
            return
        metrics = {}
        sha = sha256_file(file) if metrics_files else None
        for path in metrics_files:
            try:
                metrics.update(metrics_from_eval(_read_report(path), sha))
            except WeightsError as e:
                raise WeightsError(f"{path}: {e}") from None
        dest = add_entry(file, name=name, variant=variant, aliases=aliases, urls=urls, license=license_,
                         metrics=metrics, manifest_dir=manifest_dir, replace=force)
    click.echo(f"registered {name!r}: {dest}")


@command.command("add-graph")
@click.argument("name")
@click.option("--manifest-dir", type=click.Path(file_okay=False, path_type=Path),
              help="The manifest holding NAME (e.g. weights_manifest/ for a release); the graph goes to its "
                   "files/. [default: the user manifest; the graph goes to the cache]")
@click.option("--fp16", is_flag=True, help="Half precision inside, float32 inputs and outputs.")
@click.option("--height", type=int, default=None, help="Height traced and verified at. [default: 256]")
@click.option("--width", type=int, default=None, help="Width traced and verified at. [default: 512]")
@click.option("--force", is_flag=True, help="Export again over a graph the entry already lists.")
def add_graph_cmd(name: str, manifest_dir: Path | None, fp16: bool, height: int | None, width: int | None,
                  force: bool) -> None:
    """Export NAME's checkpoint to a verified ONNX graph and list it in NAME's manifest entry.

    A light install (no torch) then runs NAME from that graph. The entry records the graph's size,
    sha256, the checkpoint sha256 it came from and the `litematch export` command that regenerates
    it. Needs torch.
    """
    if (height is None) != (width is None):
        raise click.UsageError("give both --height and --width, or neither")
    try:
        path = add_graph(name, manifest_dir=manifest_dir, fp16=fp16, size=None if height is None else (height, width),
                         replace=force, log=lambda msg: click.echo(msg, err=True))
    except ValueError as e:                # WeightsError, and the export's argument and parity errors
        raise click.ClickException(str(e)) from None
    click.echo(f"wrote {path}; the entry of {name!r} lists it (`litematch weights verify {name}` checks it)")


command.add_command(import_cmd)
command.add_command(compose_cmd)
