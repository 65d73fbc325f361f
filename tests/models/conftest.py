"""Fixtures shared by the model tests."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Small models run fastest on one thread; on a loaded 2-core machine, intra-op
    threads that spin on each other make them several times slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(params=["attention", "edgeconv"])
def gnn(request) -> str:
    """Both node-update types."""
    return request.param
