"""Keep freed memory in the process instead of handing it back to the OS after every step.

A 640x480 step is ~4 MB of short-lived buffers (the decompressed chunk, three RGB images, two
depth images). With glibc's default, dynamic thresholds, reading steps in a random order kept
returning the top of the heap to the OS and faulting it back in, zero-filled, on the next step:
~1 ms of CPU per step (a fifth of ``step(k)``; docs/log-format.md, Read path). Asking glibc for a
fixed mmap threshold and a higher trim threshold keeps those pages: a process that reads episodes
holds up to :data:`TRIM_THRESHOLD_BYTES` of freed memory for its next allocations.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
# Blocks up to this size come from the heap (glibc's own upper bound for its dynamic threshold),
MMAP_THRESHOLD_BYTES = 32 << 20
# and this much freed memory at the heap's top stays in the process.
TRIM_THRESHOLD_BYTES = 64 << 20


@cache
def keep_freed_memory() -> bool:
    """Set the thresholds once per process; False where the C library is not glibc (nothing done)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 - glibc only: other C libraries' mallopt differ
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
