"""Keep freed CPU memory in the process, so that a training step stops paying page faults every step.

A CPU training step allocates and frees the same activations and gradients, step after step. glibc's
malloc hands large freed blocks back to the kernel (``munmap``, or trimming the top of a heap once more
than ``M_TRIM_THRESHOLD`` is free there), so the next step gets fresh pages, which the kernel faults in
and zeroes one 4 KiB page at a time. At ``configs/metaworld_cpu.json``'s shapes (batch 16) that was
~155,000 page faults, ~600 MiB of zeroed pages, per step, and ~20 % of the step's time
(``python -m lerobot_rt1.benchmark`` times both allocators side by side).

``keep_freed_memory()`` sets two ``mallopt`` parameters: no block gets a mapping of its own
(``M_MMAP_MAX`` 0: every block comes from a heap and is reused there), and a heap is trimmed only once
2 GiB of it are free. The process then keeps the peak of one step resident between steps (as it would
under jemalloc or tcmalloc), which it needs again at the next step anyway. Numbers are unchanged. The
same settings from outside the process: ``MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=2147483647``.
Where the C library is not glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import platform

M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Apply the two ``mallopt`` settings once per process; True where they are in effect."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        logging.info("RT-1: the C library is not glibc; CPU memory is left to its allocator's defaults")
        return _applied
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    _applied = bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    if not _applied:
        logging.warning("RT-1: glibc refused the mallopt settings that keep freed CPU memory in the process")
    return _applied
