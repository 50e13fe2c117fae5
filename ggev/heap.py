"""Keep freed CPU memory in the process heap while the fast form runs (glibc only).

A GGEV forward on CPU allocates and frees about a gigabyte of large tensors (full-size activations,
the correlation and DDCA volumes, every GRU step's gates). PyTorch's CPU allocator hands each one to
``malloc``; glibc serves large blocks by ``mmap`` and returns them with ``munmap`` (or trims the heap),
so every forward page-faults much of its working set back in: ~95k faults per fast forward at 192x640
(0.2 s of system time in a 2.4 s forward), none with this policy; the fast form measured 0.90x of its
time without it (benchmarks/model_speed.py, a process per mode, 1 thread, 3 rounds). PyTorch's CUDA
allocator caches freed blocks for the same reason.

:func:`retain_freed_memory` asks glibc to serve every block from its heap (``M_MMAP_MAX = 0``) and never
to give freed memory back (``M_TRIM_THRESHOLD`` maximal), so later allocations reuse pages that are
already mapped. The setting is process-wide and stays: the resident size stays at its high-water mark
(the next forward needs it again). glibc still falls back to ``mmap`` when the heap cannot grow.
On another C library (musl, macOS, Windows) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import threading

#: glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
#: Largest value mallopt accepts for the trim threshold (an int): never trim.
_NEVER_TRIM = 2**31 - 1

_lock = threading.Lock()
_state = {"retaining": False}


@functools.lru_cache(maxsize=1)
def _glibc() -> ctypes.CDLL | None:
    """The process's C library if it is glibc (has ``gnu_get_libc_version`` and ``mallopt``), else None."""
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version.restype = ctypes.c_char_p
        libc.gnu_get_libc_version()
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.mallopt.restype = ctypes.c_int
    except (OSError, AttributeError, TypeError):
        return None
    return libc


def retaining() -> bool:
    """Whether :func:`retain_freed_memory` has switched this process's malloc over."""
    return _state["retaining"]


def retain_freed_memory() -> bool:
    """Serve every allocation from glibc's heap and keep freed memory there (idempotent, process-wide).

    Returns whether the policy is in force (False where the C library is not glibc or refused).
    """
    if _state["retaining"]:
        return True
    with _lock:
        if _state["retaining"]:
            return True
        libc = _glibc()
        if libc is None:
            return False
        # Trim threshold first: once mmap is off, nothing freed may shrink the heap either.
        if libc.mallopt(_M_TRIM_THRESHOLD, _NEVER_TRIM) != 1 or libc.mallopt(_M_MMAP_MAX, 0) != 1:
            return False
        _state["retaining"] = True
    return True
