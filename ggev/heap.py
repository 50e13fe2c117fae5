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

:func:`set_malloc_options` is the one ``mallopt`` wrapper of the project: ``ggev_eval``'s scoring workers
use it for their own, milder policy (a 32 MiB mmap threshold, a 128 MiB trim threshold). This module
imports neither torch nor the network.
"""

from __future__ import annotations

import ctypes
import functools
import threading

#: glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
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


def set_malloc_options(*, trim_threshold: int | None = None, mmap_threshold: int | None = None,
                       mmap_max: int | None = None) -> bool:
    """Set glibc's malloc tunables (``mallopt``), process-wide; the ones left None keep their values.

    ``trim_threshold``: free memory at the top of the heap above this many bytes goes back to the OS;
    ``mmap_threshold``: blocks from this size are served by ``mmap`` (and unmapped on free);
    ``mmap_max``: at most this many such mappings (0: none). The trim threshold is set first, so that
    nothing freed while the others change shrinks the heap. Returns False where the C library is not
    glibc or refused a value, True otherwise.
    """
    libc = _glibc()
    if libc is None:
        return False
    for parameter, value in ((_M_TRIM_THRESHOLD, trim_threshold), (_M_MMAP_THRESHOLD, mmap_threshold),
                             (_M_MMAP_MAX, mmap_max)):
        if value is not None and libc.mallopt(parameter, value) != 1:
            return False
    return True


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
        # Trim threshold first: once mmap is off, nothing freed may shrink the heap either.
        if not set_malloc_options(trim_threshold=_NEVER_TRIM, mmap_max=0):
            return False
        _state["retaining"] = True
    return True
