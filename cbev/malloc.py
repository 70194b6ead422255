"""glibc malloc tuning for the numeric processes (see keep_freed_memory)."""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

# mallopt parameter numbers from glibc's malloc.h.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def keep_freed_memory(threshold_bytes: int = 1 << 30) -> bool:
    """Serve allocations below threshold_bytes from the heap and keep freed heap memory in the process.

    glibc maps blocks above 32 MB (and, after trimming, many smaller ones) with fresh pages on every
    allocation and returns them on free; PyTorch's CPU allocator does not cache, so each large temporary
    of the FFT and GEMM pipelines page-faults its whole size again (measured here: a 32 MB empty + fill
    costs 6.7 ms with the defaults, 0.7 ms with this setting). Peak memory is unchanged; memory freed
    after the peak stays with the process. Returns False (and changes nothing) where glibc is absent.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    trim = min(2 * threshold_bytes, 2**31 - 1)
    return bool(mallopt(_M_MMAP_THRESHOLD, int(threshold_bytes))) and bool(mallopt(_M_TRIM_THRESHOLD, trim))
