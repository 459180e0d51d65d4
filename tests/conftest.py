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
