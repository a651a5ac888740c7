"""SIGTERM (what schedulers and containers send) ends a command's worker processes with it (issue 21, item 17)."""
import os
import signal
import subprocess
import sys
import time

import pytest


@pytest.mark.slow
def test_sigterm_stops_the_workers_with_the_parent(tmp_path, small_spec):
    """Item 17: SIGTERM (what schedulers send) to `tacsim generate --workers 2` ends its workers too, and every
    other process it started (a fork server, multiprocessing's resource tracker). One analytic probe: the plan is
    not the point (no probe meshes to build in each process)."""
    proc = subprocess.Popen([sys.executable, "-m", "tacsim", "generate", "--sensor", str(small_spec), "-n", "400",
                             "--probe", "sphere:r=2", "--workers", "2", "--out", str(tmp_path / "out")],
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(workers(proc.pid)) < 2 and proc.poll() is None:
        time.sleep(0.1)
    assert len(workers(proc.pid)) >= 2, "the worker pool did not start"
    time.sleep(1.0)
    started = descendants(proc.pid)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 143
    deadline = time.monotonic() + 10  # a worker left behind runs on (or waits for tasks) far longer than this
    while time.monotonic() < deadline and running(started):
        time.sleep(0.1)
    assert running(started) == [], f"processes {running(started)} still running after the parent got SIGTERM"
    assert proc.stderr.read().strip().splitlines()[-1].startswith("terminated")


def descendants(pid):
    """Every process below `pid` (children, their children, ...)."""
    out, todo = [], [pid]
    while todo:
        kids = children(todo.pop())
        out += kids
        todo += kids
    return out


def workers(pid):
    """The pool's workers among the descendants of `pid`: spawned ones are its children, forked ones the children
    of its fork server; neither the fork server itself nor multiprocessing's resource tracker counts."""
    found = []
    for p in descendants(pid):
        cmd = cmdline(p)
        if "resource_tracker" in cmd or ("forkserver" in cmd and parent(p) == pid):
            continue
        found.append(p)
    return found


def children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def cmdline(pid):
    try:
        return open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def parent(pid):
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def running(pids):
    return [pid for pid in pids if os.path.exists(f"/proc/{pid}") and "Z" not in state(pid)]


def state(pid):
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"
