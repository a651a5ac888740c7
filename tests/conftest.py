"""Shared test set-up."""
from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """Test tensors are small: threads gain nothing, and on 2 shared cores OpenMP spin-waiting made the T3
    tests ~5x slower (tacsim.runtime does the same beside Taichi)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """Loader index and statistics caches in the test's own folder, never the user's ~/.cache."""
    monkeypatch.setenv("TACSIM_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def small_spec(tmp_path_factory):
    """The built-in mini at a quarter of its resolution (fast), as a user spec file."""
    spec = yaml.safe_load((REPO / "sensors/specs/mini.yaml").read_text())
    spec["name"] = "mini_small"
    spec["mechanics"]["dx_mm"] = 0.24
    spec["camera"]["resolution"] = [60, 80]
    path = tmp_path_factory.mktemp("spec") / "mini_small.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path
