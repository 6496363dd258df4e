"""Keep freed tensor memory in the process on glibc, instead of handing it back to the kernel at every step.

A CPU training step allocates and frees the same few hundred MB of activations each time. glibc serves
blocks above its mmap threshold with fresh `mmap`s and trims the heap top when it is freed, so every step
faults the same pages in again (tens of thousands of minor page faults a second, ~10% of the CPU in the
kernel on a 2-core machine). Raising the mmap and trim thresholds keeps those pages mapped; the process's
peak memory is unchanged, it just is not returned between steps.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import platform

logger = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # glibc's largest allowed value on 64-bit; a step's activations are mostly smaller
TRIM_THRESHOLD = 4 << 30
_done = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (once); False where there is no glibc."""
    global _done
    if _done:
        return True
    if platform.system() != "Linux":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others have no mallopt
        return False
    ok = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    if not ok:
        logger.debug("mallopt refused the thresholds; the allocator keeps its defaults")
    _done = ok
    return ok
