"""Model tests run on one thread; the synthetic dataset (spheres.py) and `tiny` are in
tests/conftest.py."""

import pytest
import torch


@pytest.fixture(scope="session", autouse=True)
def one_thread() -> None:
    """The test machine is shared: one thread avoids OpenMP spin contention (10x here)."""
    torch.set_num_threads(1)
