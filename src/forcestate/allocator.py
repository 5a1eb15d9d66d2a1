"""The C allocator of the ``forcestate`` command: keep freed large blocks for reuse.

glibc's ``malloc`` serves every block above its mmap threshold (at most 32 MiB) with a
fresh ``mmap`` and returns it with ``munmap`` when freed, so each temporary numpy array of
a long record (80 MB per channel at 1e7 samples) is a new mapping whose pages the kernel
must fault in and zero again.  On the shared 2-core machine of the benchmarks this cost
more system time than the arithmetic: 20 temporaries of 80 MB took 1.9 s (0.8 s of it in
the kernel) against 0.5 s with the blocks reused.  :func:`reuse_large_blocks` raises the
mmap threshold and the trim threshold (``mallopt``), so freed blocks stay in the heap and
are reused by the next array of that size.

Only the command line calls it (it owns its process); ``import forcestate`` and the API
change nothing.  Elsewhere than glibc (macOS, musl, Windows) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
_M_MMAP_THRESHOLD = -3
_THRESHOLD = 1 << 30  # blocks up to 1 GiB come from the heap (the largest allowed on 64-bit)


def reuse_large_blocks() -> bool:
    """Ask glibc to keep and reuse freed blocks of up to 1 GiB; True when it agreed."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _THRESHOLD)
    )
