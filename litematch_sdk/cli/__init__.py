"""The `litematch` command line: one click group, one module per subcommand."""
from __future__ import annotations

import click

from .. import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="litematch")
def main() -> None:
    """LiteMatch stereo matching: infer, export, train, evaluate and benchmark."""


def _register() -> None:
    from importlib import import_module

    for name in ("info", "infer", "export", "weights", "train", "eval", "bench"):
        try:
            mod = import_module(f"{__name__}.{name}_cmd")
        except ModuleNotFoundError as e:          # a subcommand module not written yet
            if e.name != f"{__name__}.{name}_cmd":
                raise
            continue
        main.add_command(mod.command)


_register()
