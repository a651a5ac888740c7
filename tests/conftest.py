"""Shared test set-up."""
import os
from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[1]

MAX_XDIST_WORKERS = 4


@pytest.hookimpl(optionalhook=True)  # pytest-xdist's hook (a test dependency); no error without it
def pytest_xdist_auto_num_workers(config):
    """`-n auto` (pyproject's addopts): one worker per core, at most MAX_XDIST_WORKERS. Each worker imports torch,
    Taichi and the T3 model (1-3 GB resident), and several tests start 2-3 processes of their own: past a few
    workers a large machine gains little and a small one runs out of memory. One test file: no workers (its
    tests would all go to one worker anyway; each extra worker only imports everything again)."""
    files = {arg.split("::")[0] for arg in config.args}
    if len(files) == 1 and os.path.isfile(files.pop()):
        return 0
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_XDIST_WORKERS))


def pytest_collection_modifyitems(config, items):
    """Modules with `slow` tests (worker processes, tens of seconds each) run first, the rest in their usual
    order: under xdist a slow module that starts last would keep one worker busy after the others are done."""
    slow = {item.module.__name__ for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.module.__name__ not in slow)  # stable: the order within a module is kept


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
