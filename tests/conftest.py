"""Shared test set-up."""
import pytest
import torch


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """Test tensors are small: threads gain nothing, and on 2 shared cores OpenMP spin-waiting made the T3
    tests ~5x slower (tacsim.runtime does the same beside Taichi)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
