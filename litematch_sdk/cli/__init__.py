"""The `litematch` command line: one click group, one module per subcommand.

Subcommands are imported only when used, so `litematch --version` and `litematch info
FILE.onnx` start without importing torch. A subcommand that needs an optional dependency the
install lacks (torch on a light install) exits with the ``pip install "litematch-sdk[EXTRA]"``
that adds it, not a traceback.
"""
from __future__ import annotations

from importlib import import_module

import click

from .. import __version__
from ..core.extras import MissingExtraError, is_missing, missing_extra

#: command name -> module (its module-level `command`), or "module:attribute" for a second command in it
SUBCOMMANDS = {
    "infer": "infer_cmd",
    "video": "video_cmd",
    "camera": "video_cmd:camera_command",
    "rectify": "rectify_cmd",
    "export": "export_cmd",
    "info": "info_cmd",
    "weights": "weights_cmd",
    "train": "train_cmd",
    "eval": "eval_cmd",
    "bench": "bench_cmd",
    "serve": "serve_cmd",
    "data": "data_cmd",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(SUBCOMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in SUBCOMMANDS:
            return None
        module, _, attr = SUBCOMMANDS[name].partition(":")
        return getattr(import_module(f"{__name__}.{module}"), attr or "command")

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except MissingExtraError as e:
            raise click.ClickException(str(e)) from None
        except ImportError as e:           # a module that imports torch directly (model, train)
            if not is_missing(e):
                raise
            purpose = f"`litematch {ctx.invoked_subcommand}`"
            raise click.ClickException(str(missing_extra(e.name or "torch", purpose))) from None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="litematch")
def main() -> None:
    """LiteMatch stereo matching: infer, export, train, evaluate and benchmark.

    \b
    litematch infer left.png right.png -o disp.png
    litematch rectify left.png right.png --calib rig.yaml -o rectified/
    litematch export --variant ir --iters 4
    litematch weights list
    litematch serve
    """
