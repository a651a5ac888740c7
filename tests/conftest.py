"""Shared test set-up."""
import os
from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[1]

MAX_XDIST_WORKERS = 4
RAM_TEMP_ROOT = Path("/dev/shm")
RAM_TEMP_MIN_FREE = 4 * 2**30  # bytes; a whole run's tmp_path folders peak at ~2 GB (T3 checkpoints with the MAE decoder)


def _temp_root_in_ram():
    """tmp_path folders on a RAM file system (Linux's /dev/shm) unless the user chose a root (PYTEST_DEBUG_TEMPROOT,
    pytest's documented variable; --basetemp wins over both): the code under test fsyncs every file it commits
    (checkpoints, shards), which on a disk made the T3 tests wait ~40 % of their time (76 s -> 47 s for four T3
    modules, the same CPU). Passed tests' folders are removed as they finish (pyproject: tmp_path_retention_policy
    = failed), so the RAM holds only the folders of running and failed tests."""
    if os.environ.get("PYTEST_DEBUG_TEMPROOT") or not RAM_TEMP_ROOT.is_dir() or not os.access(RAM_TEMP_ROOT, os.W_OK):
        return
    try:
        import shutil

        if shutil.disk_usage(RAM_TEMP_ROOT).free < RAM_TEMP_MIN_FREE:
            return
    except OSError:
        return
    os.environ["PYTEST_DEBUG_TEMPROOT"] = str(RAM_TEMP_ROOT)


_temp_root_in_ram()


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
