"""Ray is an optional extra: import it with a message that names the extra when it is missing."""
from __future__ import annotations

from types import ModuleType

RAY_EXTRA = "pip install 'litematch-sdk[ray]'"


class RayMissingError(ImportError):
    """Ray Data is not installed."""


def import_ray() -> ModuleType:
    """The `ray` module with `ray.data` loaded, or a `RayMissingError` telling how to install it."""
    try:
        import ray
        import ray.data  # noqa: F401  (Ray Data ships in ray[data], not in the bare ray wheel's core)
    except ImportError as e:
        raise RayMissingError(f"distributed inference needs Ray Data, which is not installed ({e}); "
                              f"install the extra: {RAY_EXTRA}") from e
    return ray
