"""What the commands share: the options read from the backend table, and small helpers."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from ..backends import registry


def backend_option(*, default: str = registry.AUTO, extra: tuple[str, ...] = ()) -> Callable[[Any], Any]:
    """``--backend``: the choices and the help come from `litematch_sdk.backends.registry`."""
    return click.option("--backend", type=click.Choice([*registry.choices(), *extra]), default=default,
                        show_default=True, help=registry.help_text())


def device_option() -> Callable[[Any], Any]:
    """``--device``: every device kind some backend runs on."""
    return click.option("--device", type=click.Choice(registry.devices()), default="cpu", show_default=True)
