"""Keep the contact solver's freed output arrays in the process instead of handing them back to the kernel (glibc).

A batch of B contact problems returns about 5 kB of arrays per problem (20 MB at B = 4096), allocated afresh
by every call. glibc serves allocations that large with `mmap` and unmaps them on free, or trims the heap
once more than twice the largest such block lies free at its top; either way the next call gets fresh pages
and page-faults every one of them back in while the kernel zeroes it. On two numba threads those faults
serialise on the page-table locks: measured on a 4096-problem batch, 109k solves/s with glibc's defaults
against 125k with the thresholds below, and 1.73x against 1.97x the one-thread rate.

Fixed thresholds (32 MB for `mmap`, 64 MB of free heap kept before trimming) let the heap reuse the previous
call's memory; a process holds at most that much more than it uses. A user who tunes malloc themselves (the
`GLIBC_TUNABLES` malloc tunables or the `MALLOC_*_` variables) keeps their settings, and any other C library
is left alone.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import sys
from collections.abc import Mapping

_log = logging.getLogger(__name__)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 << 20
TRIM_THRESHOLD_BYTES = 64 << 20


def user_tuned_malloc(environ: Mapping[str, str] = os.environ) -> bool:
    """Whether the environment already sets glibc malloc's thresholds."""
    tunables = environ.get("GLIBC_TUNABLES", "")
    if "glibc.malloc." in tunables:
        return True
    return any(name in environ for name in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_"))


@functools.cache  # once per process: the thresholds are the process's
def keep_freed_outputs() -> bool:
    """Set glibc's mmap and trim thresholds once per process; True when they are (now or before) set by us.

    False, with nothing changed, off Linux, off glibc, or when the user tuned malloc through the environment.
    """
    applied = False
    if sys.platform.startswith("linux") and not user_tuned_malloc():
        try:
            libc = ctypes.CDLL("libc.so.6")
            mallopt = libc.mallopt
        except (OSError, AttributeError):
            mallopt = None
        if mallopt is not None:
            mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
            mallopt.restype = ctypes.c_int
            applied = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
                mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
            )
            if not applied:
                _log.warning("glibc refused the malloc thresholds; large solver batches will page-fault")
    return applied
