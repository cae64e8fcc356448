"""Keep freed memory in the process instead of handing it back to the OS after each update.

Each update step allocates and frees activations and gradients of 64-256 KiB. glibc's
malloc serves blocks that size with mmap, or trims them off the top of the heap when they
are freed, so the next update faults every page in again: about 250 page faults and 8% of
an update on HalfCheetah's 256-256 networks on one core. Raising the thresholds keeps those
pages mapped, for a few MiB more resident memory. A training process calls this once.
"""

from __future__ import annotations

import ctypes
import ctypes.util

# mallopt parameters, from glibc's malloc.h.
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
_MIB = 1024 * 1024


def keep_freed_memory() -> bool:
    """Tune glibc malloc for a loop of same-sized allocations. False where it is not glibc."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    # 32 MiB is glibc's largest mmap threshold on 64-bit; setting it also stops the dynamic
    # adjustment. Freed memory stays until 512 MiB of it sits unused at the heap's top.
    return all(mallopt(param, value) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, 32 * _MIB), (_M_TRIM_THRESHOLD, 512 * _MIB), (_M_TOP_PAD, 16 * _MIB)))
