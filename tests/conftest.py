import dataclasses
import hashlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _threads():
    """CI machines have 2 cores: keep torch from oversubscribing them."""
    torch.set_num_threads(2)


@pytest.fixture
def isolated_home(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """An empty manifest and cache (no user checkpoint or exported graph leaks in); one torch thread."""
    root = tmp_path_factory.mktemp("home")
    (root / "manifest").mkdir()
    monkeypatch.setenv("LITEMATCH_MANIFEST_DIR", str(root / "manifest"))
    monkeypatch.setenv("LITEMATCH_HOME", str(root / "home"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield root / "home"
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ~0.16M-parameter random-init base LiteMatch (`helpers.TINY`) saved as a float32 checkpoint."""
    from helpers import tiny_model
    from litematch_sdk.weights import save_checkpoint

    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", tiny_model("base"), half=False)


#: How `tiny_graph` is exported: exactly as `add_graph(name, size=(64, 128))` exports a checkpoint, so the
#: light-install release of the same checkpoint reuses it through `export_once`.
TINY_EXPORT = {"dynamic": True, "height": 64, "width": 128, "fp16": False, "iters": None, "random_init": False}


def _weights_digest(model: torch.nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


@pytest.fixture(scope="session")
def export_once(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Any]:
    """`litematch_sdk.exporting.export.export_onnx`, run once per session for each distinct export: a call with the
    same config, weights and arguments (all of them but `log`) as an earlier one gets a copy of that
    graph and its report. One dynamo export takes about a minute on a 2-core machine; a test that
    monkeypatches this in (see test_light_install.py) runs the same code path on the same graph."""
    import inspect

    from litematch_sdk.exporting import export

    real = export.export_onnx
    assert real.__module__ == "litematch_sdk.exporting.export", "export_once must wrap the real exporter"
    signature = inspect.signature(real)
    store = tmp_path_factory.mktemp("exported")
    done: dict[tuple, Any] = {}

    def run(model: torch.nn.Module, path: str | os.PathLike, **kwargs: Any) -> Any:
        bound = signature.bind(model, path, **kwargs)
        bound.apply_defaults()
        args = {k: v for k, v in bound.arguments.items() if k not in ("model", "path", "log")}
        key = (repr(model.cfg), _weights_digest(model), tuple(sorted(args.items())))
        if key not in done:
            threads = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                done[key] = real(model, store / f"{len(done)}.onnx", **kwargs)
            finally:
                torch.set_num_threads(threads)
        report = done[key]
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(report.path, path)
        return dataclasses.replace(report, path=Path(path))

    return run


@pytest.fixture(scope="session")
def tiny_export(tiny_ckpt: Path, export_once: Callable[..., Any], tmp_path_factory: pytest.TempPathFactory
                ) -> tuple[torch.nn.Module, Any]:
    """`tiny_ckpt` loaded and exported once per test session (dynamic, verified at 64x128 and 96x160),
    with the ExportReport: the backend tests check its parity, tests/test_export.py its graph."""
    from litematch_sdk.weights import load_model

    model, info = load_model(tiny_ckpt)
    path = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    return model, export_once(model, path, weights_sha256=info.sha256, **TINY_EXPORT)


@pytest.fixture(scope="session")
def tiny_graph(tiny_export: tuple[torch.nn.Module, Any]) -> Path:
    """The graph of `tiny_export`, shared because one export takes about a minute on a 2-core machine."""
    return tiny_export[1].path
