from collections.abc import Iterator
from pathlib import Path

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


@pytest.fixture(scope="session")
def tiny_graph(tiny_ckpt: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`tiny_ckpt` exported once per test session (dynamic, smallest trace size; the backend tests
    check its parity), shared because one export takes tens of seconds on a 2-core machine."""
    from litematch_sdk.runtime.export import export_onnx
    from litematch_sdk.weights import load_model

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    model, info = load_model(tiny_ckpt)
    path = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    try:
        export_onnx(model, path, height=64, width=64, verify=False, weights_sha256=info.sha256)
    finally:
        torch.set_num_threads(threads)
    return path
