"""SIGTERM (what schedulers and containers send) ends a command's worker processes with it (issue 21, item 17)."""
import os
import signal
import subprocess
import sys
import time

import pytest


@pytest.mark.slow
def test_sigterm_stops_the_workers_with_the_parent(tmp_path, small_spec):
    """Item 17: SIGTERM (what schedulers send) to `tacsim generate --workers 2` ends its workers too."""
    proc = subprocess.Popen([sys.executable, "-m", "tacsim", "generate", "--sensor", str(small_spec), "-n", "400",
                             "--workers", "2", "--out", str(tmp_path / "out")], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(children(proc.pid)) < 2:
        time.sleep(0.2)
    workers = children(proc.pid)
    assert len(workers) >= 2, "the worker pool did not start"
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 143
    time.sleep(1.0)
    alive = [pid for pid in workers if os.path.exists(f"/proc/{pid}") and "Z" not in state(pid)]
    assert alive == [], f"workers {alive} still running after the parent got SIGTERM"
    assert proc.stderr.read().strip().splitlines()[-1].startswith("terminated")


def children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def state(pid):
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"
