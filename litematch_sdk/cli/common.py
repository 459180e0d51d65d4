"""What the commands share: the options read from the backend table, and small helpers."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from ..backends import registry
from ..precision import ALIASES, PRECISIONS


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
