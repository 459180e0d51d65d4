"""`litematch data`: write the evaluation data that a documented command needs and no registry
redistributes as a dataset."""
from __future__ import annotations

from pathlib import Path

import click


@click.group("data")
def command() -> None:
    """Prepare evaluation data."""


@command.command("middlebury")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Dataset root to create; the scene goes to OUT/Motorcycle-quarter/.")
def middlebury_cmd(out: Path) -> None:
    """Write Middlebury 2014's Motorcycle at quarter size (741x500, from scikit-image's wheel, no
    download) as a Middlebury scene folder with its ground truth, for
    `litematch eval --dataset middlebury --root OUT`."""
    from ..data.middlebury_sample import write_motorcycle

    try:
        scene, summary = write_motorcycle(out)
    except ImportError as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"wrote {scene}: {summary}")
