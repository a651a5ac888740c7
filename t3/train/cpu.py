"""CPU training: keep freed memory in the process instead of handing it back to the kernel.

glibc serves every block over its mmap threshold (at most 32 MiB) with a fresh mmap and unmaps it on free, so a
training step that allocates the same large activations each time (the MAE decoder's attention probabilities are
[32, 16, 197, 197] = 40 MB in bf16, their gradients twice that) page-faults all of them in again: on this VM that
cost as much as the matmuls around them. `keep_freed_memory()` turns mmap off and trimming down (mallopt), so
after the first steps every allocation is served from memory the process already owns. Measured with
bench/bench_t3_train.py (--compare): T3-tiny bf16 MAE step +30-45%, classification +10%.

The price is that the process keeps its peak heap for its lifetime (what it would touch again next step anyway).
A no-op outside glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1   # glibc mallopt parameters (malloc.h)
M_MMAP_MAX = -4
DEFAULT_MMAP_MAX = 65536
DEFAULT_TRIM_THRESHOLD = 128 * 1024
KEEP_TRIM_THRESHOLD = 2**31 - 1   # an int: the largest mallopt takes

_state = {"kept": False}


def _libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc if hasattr(libc, "mallopt") else None
    except OSError:
        return None


def keep_freed_memory(on: bool = True) -> bool:
    """Serve large allocations from the heap and never trim it (on), or glibc's defaults (off).
    Returns whether the setting took effect (False without glibc)."""
    libc = _libc()
    if libc is None:
        return False
    ok = libc.mallopt(M_MMAP_MAX, 0 if on else DEFAULT_MMAP_MAX) == 1
    ok &= libc.mallopt(M_TRIM_THRESHOLD, KEEP_TRIM_THRESHOLD if on else DEFAULT_TRIM_THRESHOLD) == 1
    _state["kept"] = on and ok
    return ok


def freed_memory_kept() -> bool:
    return _state["kept"]


# ----------------------------------------------------------------------------------------------
# bf16: only where the hardware has it
# ----------------------------------------------------------------------------------------------
BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")   # x86 (/proc/cpuinfo); aarch64 lists "bf16"


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 matmuls natively (AVX512-BF16 or AMX on x86, the bf16 extension on arm).
    Without it torch emulates bf16: measured ~80x slower than fp32 for a 1024^2 matmul on an AVX2-only EPYC."""
    import platform

    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return platform.machine().lower() in ("arm64",)   # Apple silicon has bf16; elsewhere assume not
    flags = set()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            flags.update(line.split(":", 1)[-1].split())
    return any(f in flags for f in BF16_CPU_FLAGS) or "bf16" in flags


def resolve_precision(precision: str, device_type: str) -> str:
    """The precision a run really uses: bf16 autocast on a GPU or a CPU with native bf16, else fp32."""
    if precision == "bf16" and device_type == "cpu" and not cpu_has_native_bf16():
        return "fp32"
    return precision
