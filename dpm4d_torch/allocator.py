"""Process memory settings for repeated per-frame work (glibc ``malloc``).

Detection allocates the same few tens of MB every frame (the response canvas, the
distance-transform maps, the messages). glibc returns freed blocks of that size to the
kernel (``mmap``/``munmap`` above its dynamic threshold, heap trimming below it), so every
frame pays a page fault per 4 KiB page of them again: about 7000 faults, 12 % of a
320×240 RGB-D frame on the project's machine (``python -m dpm4d_torch.bench pipeline``).
:func:`retain_freed_memory` keeps such blocks in the process for reuse: allocations up to
``mmap_threshold`` come from the heap, and the heap is trimmed only above
``trim_threshold`` of free memory at its top. Peak memory is unchanged; the resident size
stays near the peak between frames.

The entry points (``eval.py``, ``python -m dpm4d_torch.bench``, ``.demo``, ``.detect``) call it;
library users call it once at start-up. ``DPM4D_RETAIN_MEMORY=0`` turns it off. It does
nothing where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["retain_freed_memory"]

_M_TRIM_THRESHOLD = -1  # glibc malloc.h
_M_MMAP_THRESHOLD = -3
_MIB = 1 << 20
_applied: dict = {}


def retain_freed_memory(mmap_threshold: int = 32 * _MIB, trim_threshold: int = 256 * _MIB) -> bool:
    """Keep freed blocks up to ``mmap_threshold`` bytes in the process (glibc ``mallopt``).

    Args:
        mmap_threshold: allocations of at most this many bytes come from the heap (glibc
            accepts up to 32 MiB on 64-bit systems); larger ones are mapped and unmapped.
        trim_threshold: free memory at the top of the heap kept before it is returned.

    Returns:
        ``True`` when the settings are in force (now or from an earlier call), ``False``
        when turned off by ``DPM4D_RETAIN_MEMORY=0`` or not on glibc.

    Raises:
        ValueError: a threshold is not a positive integer (the argument is named).
    """
    for name, v in (("mmap_threshold", mmap_threshold), ("trim_threshold", trim_threshold)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{name}: expected a positive number of bytes, got {v!r}")
    if os.environ.get("DPM4D_RETAIN_MEMORY", "1").strip() == "0" or not sys.platform.startswith("linux"):
        return False
    key = (mmap_threshold, trim_threshold)
    if _applied.get("key") == key:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    if not hasattr(ctypes.CDLL(None), "gnu_get_libc_version"):  # glibc only (musl has no mallopt tuning)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    if not (mallopt(_M_MMAP_THRESHOLD, mmap_threshold) and mallopt(_M_TRIM_THRESHOLD, trim_threshold)):
        return False
    _applied["key"] = key
    return True
