"""Keeping freed memory in the training process (glibc's allocator).

glibc serves blocks above its mmap threshold (32 MB at most) with fresh mappings and unmaps them
when freed, so every training step's large tensors (the contrastive similarity matrix alone is
4,096 x 4,610 floats, 75 MB, several times per step) come back as new pages that the kernel
faults in on first touch. On this project's 2-core CPU that was about 20 % of a 1-thread training step.
Serving every block from the heap and keeping the freed heap makes the next step reuse the same
pages. The cost is that the process keeps its peak memory until it exits, which a training
process does anyway. (PyTorch's CPU tuning guide suggests jemalloc or tcmalloc for the same
reason; this needs neither.)
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

LOG = logging.getLogger(__name__)

# mallopt parameters, from glibc's malloc.h
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
# glibc's own starting values (its mmap threshold then adapts between 128 KiB and 32 MiB, so a
# 75 MB block is mapped afresh either way).
_DEFAULT_MMAP_MAX = 65536
_DEFAULT_TRIM_THRESHOLD = 128 * 1024


def keep_freed_memory(keep: bool = True) -> bool:
    """Make this process's allocator keep and reuse freed memory (or, `keep=False`, hand it back
    as glibc does by default); True where it took effect (glibc), False with another C library,
    where nothing changes."""
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError, TypeError):
        LOG.debug("no mallopt in the C library (%s): freed memory is handled as usual", name)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # mallopt takes an int: a 2 GiB trim threshold keeps all that a step frees.
    mmap_max, trim = (0, 2**31 - 1) if keep else (_DEFAULT_MMAP_MAX, _DEFAULT_TRIM_THRESHOLD)
    return mallopt(_M_MMAP_MAX, mmap_max) == 1 and mallopt(_M_TRIM_THRESHOLD, trim) == 1
