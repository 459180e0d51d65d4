import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _threads():
    """CI machines have 2 cores: keep torch from oversubscribing them."""
    torch.set_num_threads(2)
