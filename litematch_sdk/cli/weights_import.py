"""`litematch weights import` (a foreign checkpoint through a weight map) and `litematch weights compose`
(an IR starting point of two checkpoints); both need torch, imported when they run."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from ..core.config import VARIANTS
from ..weights import WeightsError


def read_config_file(path: Path | None) -> dict[str, Any] | None:
    """The LiteMatchConfig fields of a --config JSON file (None without one)."""
    if path is None:
        return None
    try:
        fields = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise click.BadParameter(f"{path} is not a readable JSON file ({e})", param_hint="--config") from None
    if not isinstance(fields, dict):
        raise click.BadParameter(f"{path} must hold a JSON object of LiteMatchConfig fields", param_hint="--config")
    fields.pop("variant", None)              # --variant decides it
    return fields


config_option = click.option(
    "--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
    help="JSON object of LiteMatchConfig fields of the file's model (over the variant's paper config, and the "
         "map's config); needed when it is not the paper's size.")


@click.command("import")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--map", "map_ref", required=True,
              help="Weight map: a YAML or TOML file, or the name of a shipped map (raft-stereo-update-block).")
@click.option("--name", required=True, help="Name of the new entry.")
@click.option("--variant", required=True, type=click.Choice(VARIANTS), help="Variant the weights are for.")
@config_option
@click.option("--alias", "aliases", multiple=True, help="Another name for it (repeatable).")
@click.option("--license", "license_", default="unspecified", show_default=True, help="License of the weights.")
@click.option("--manifest-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write the entry here instead of the user manifest.")
@click.option("--force", is_flag=True, help="Overwrite an existing entry of the same name.")
def import_cmd(file: Path, map_ref: str, name: str, variant: str, config_file: Path | None,
               aliases: tuple[str, ...], license_: str, manifest_dir: Path | None, force: bool) -> None:
    """Map foreign checkpoint FILE onto LiteMatch and register it under --name.

    FILE is read without running code (weights_only): a bare state dict, {"model": ...} or
    {"state_dict": ...}, DataParallel's module. prefixes stripped. The map renames, slices,
    reshapes and scales its tensors and sets config switches; every model tensor must be filled
    with the right shape and every file tensor used or ignored by name, else nothing is registered
    and the message lists each problem with its shape. The result must run and be finite; its
    entry records FILE's sha256 and the map's.
    """
    from ..weights.importing import import_weights

    try:
        dest = import_weights(file, name=name, variant=variant, map_ref=map_ref, config=read_config_file(config_file),
                              aliases=aliases, license=license_, manifest_dir=manifest_dir, replace=force)
    except WeightsError as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"registered {name!r}: {dest}")


@click.command("compose")
@click.option("--stage1", required=True, help="Checkpoint or manifest name whose stage-1 weights to take.")
@click.option("--ir", "ir", required=True, help="IR checkpoint or manifest name whose refinement and IR head to take.")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path), help="Checkpoint to write.")
def compose_cmd(stage1: str, ir: str, out: Path) -> None:
    """Write an IR starting point: --stage1's encoders and cost-volume refinement with --ir's
    refinement module and IR head.

    For IR training after stage 1 was trained further (the README's training recipe), so the IR
    head continues instead of starting from scratch:

    \b
    litematch weights compose --stage1 runs/s1/last.pt --ir ir --out runs/ir_init.pt
    litematch train --stage 3 --variant ir --iters 4 --init runs/ir_init.pt --out runs/ir

    The file's provenance nests both parents' histories (`litematch weights list` counts their runs).
    """
    from ..weights.compose import compose_ir

    try:
        click.echo(f"wrote {compose_ir(stage1, ir, out)}")
    except WeightsError as e:
        raise click.ClickException(str(e)) from None
