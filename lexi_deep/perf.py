"""Process-level performance settings for CPU training (opt-in)."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["retain_freed_memory"]

_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_DEFAULT_TRIM, _DEFAULT_MMAP_MAX = 128 * 1024, 65536


def retain_freed_memory(enable: bool = True) -> bool:
    """Keep freed memory in the process instead of returning it to the OS (glibc only).

    glibc serves allocations above its mmap threshold (at most 32 MB) with fresh ``mmap``
    pages and unmaps them on free, so every training step that allocates large activations
    (B batched agents at batch 2048: 67 MB tensors) page-faults on first touch: 3.8e5 minor
    faults per step measured at B = 16, batch 2048, which made a batched agent 1.7x slower
    than one agent alone. ``enable=True`` sets ``M_MMAP_MAX = 0`` (serve everything from the
    heap) and ``M_TRIM_THRESHOLD`` to 2 GB (never shrink it), so steps reuse the same pages;
    the cost is that the process keeps its peak memory. ``enable=False`` restores glibc's
    defaults. Returns whether the setting was applied (False off glibc/Linux).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mmap_max, trim = (0, 2**31 - 1) if enable else (_DEFAULT_MMAP_MAX, _DEFAULT_TRIM)
    return bool(mallopt(_M_MMAP_MAX, mmap_max)) and bool(mallopt(_M_TRIM_THRESHOLD, trim))
