"""Keep freed memory in the process instead of handing it back to the OS after every render.

A render-and-compare step allocates and frees tens of megabytes of temporaries (the largest
are texture gradients and coverage tiles, several MB each). With glibc's default, dynamic
thresholds, freed blocks at the top of the heap are returned to the kernel as soon as they
add up to twice the largest recent block, so the next step takes them back as fresh pages and
pays a page fault and a kernel zero-fill for every 4 KiB (``benchmarks/bench_render.py``
measures the cost: its "monodr, glibc" rows). Other allocators avoid this by caching (it is why
jemalloc / tcmalloc are often preloaded for PyTorch on the CPU); here two ``mallopt`` settings
do it: blocks up to 32 MiB come from the heap, and the heap is trimmed only beyond 2 GiB free.

This changes the whole process, so the library never calls it on import: the commands that
render (the benchmark, and the fitter and trainer) call it at start-up, and so can scripts.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's upper bound on 64-bit systems
_TRIM_THRESHOLD = 2**31 - 1


def keep_freed_memory() -> bool:
    """Ask glibc to keep freed blocks for reuse (see the module docstring).

    Returns True when the settings took effect, False where there is no glibc ``mallopt``
    (macOS, Windows, musl): there it does nothing. Calling it again is harmless.

    >>> isinstance(keep_freed_memory(), bool)
    True
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # The mmap threshold first: setting either one turns off glibc's dynamic adjustment of
    # both, and a fixed 128 KiB default would send every large block to mmap.
    return mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD) == 1 and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
