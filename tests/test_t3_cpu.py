"""t3/cpu.py: with keep_freed_memory() a freed large block stays in the process (no fresh page faults next
step); with glibc's defaults it goes back to the kernel."""
import sys

import pytest
import torch

from tacsim.t3.cpu import freed_memory_kept, keep_freed_memory


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def touch_and_free(mb: int = 96) -> float:
    """RSS growth that remains after a touched, freed tensor of `mb` MiB."""
    before = rss_mb()
    x = torch.ones(mb * 2**18)   # float32: mb MiB, every page written
    del x
    return rss_mb() - before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_freed_blocks_stay_only_when_kept():
    try:
        assert keep_freed_memory(False)
        assert not freed_memory_kept()
        assert touch_and_free() < 16          # unmapped on free
        assert keep_freed_memory(True) and freed_memory_kept()
        kept = touch_and_free()
        assert kept > 64                      # still mapped: the next step reuses it without page faults
        assert touch_and_free() < 16          # ...and it is reused, not grown again
    finally:
        keep_freed_memory(False)
