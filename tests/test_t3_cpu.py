"""t3/train/cpu.py: with keep_freed_memory() a freed large block stays in the process (no fresh page faults next
step). Measured in a fresh interpreter: the heap of a test process that already trained models may hold free
memory a new block reuses, which would hide the effect. Only that claim is asserted: what glibc's defaults do
with a freed block (unmapped: 1 MiB left in 5 of 5 runs here, but 96 MiB once inside a CI run) and whether the
next block lands in the kept one (3 of 5 runs grew again) vary from run to run, so they are not."""
import json
import subprocess
import sys

import pytest

PROBE = r"""
import json, torch
from tacsim.t3.train.cpu import freed_memory_kept, keep_freed_memory

def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024

def touch_and_free(mb=96):
    before = rss_mb()
    x = torch.ones(mb * 2**18)   # float32: mb MiB, every page written
    del x
    return rss_mb() - before

out = {"off_ok": keep_freed_memory(False), "off_kept": freed_memory_kept(), "off": touch_and_free()}
out.update(on_ok=keep_freed_memory(True), on_kept=freed_memory_kept(), on=touch_and_free(), again=touch_and_free())
print(json.dumps(out))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_freed_blocks_stay_only_when_kept():
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["off_ok"] and not m["off_kept"]
    assert m["on_ok"] and m["on_kept"] and m["on"] > 64         # still mapped after the free
