"""`litematch serve`: stereo disparity as an HTTP service and a page to try it.

FastAPI on uvicorn, bounded and observable (see `docs/serving.md`): models load once at
start-up, inference runs on a bounded thread pool (a full queue answers 503 with Retry-After),
bodies and pixels are capped, each request has a deadline, every error is JSON and the server
binds to 127.0.0.1 unless told otherwise. Needs the optional extra: ``pip install "litematch-sdk[serve]"``.

    from litematch_sdk.serve import ServeSettings, create_app, load_models
    app = create_app(load_models(["base"]), ServeSettings(), rigs=load_rigs(["stereo.yaml"]))
"""
from __future__ import annotations

import importlib.util

#: import name -> PyPI name of what the `serve` extra installs
EXTRA_MODULES = {"fastapi": "fastapi", "uvicorn": "uvicorn", "python_multipart": "python-multipart",
                 "prometheus_client": "prometheus-client"}


def missing_packages() -> list[str]:
    """The PyPI names of the `serve` extra's packages that are not installed."""
    return [pkg for mod, pkg in EXTRA_MODULES.items() if importlib.util.find_spec(mod) is None]


_missing = missing_packages()
if _missing:
    raise ImportError(f"litematch serve needs the 'serve' extra ({', '.join(_missing)} not installed): "
                      'pip install "litematch-sdk[serve]"')

from .app import create_app  # noqa: E402  (after the check, so a missing extra gets the message above)
from .models import load_models, load_rigs  # noqa: E402
from .settings import ServeSettings  # noqa: E402

__all__ = ["ServeSettings", "create_app", "load_models", "load_rigs", "missing_packages"]
