"""Allocator settings that keep the memory a parse frees from staying resident.

A parse allocates and frees column-sized buffers (numpy and Arrow) of a few MB each. With the
defaults, freed memory stays in the process: glibc raises its mmap threshold to the largest
block freed so far (up to 32 MiB), so later blocks of that size come from the heap, and freed
heap blocks between live ones are not returned to the system; Arrow's mimalloc pool keeps
freed segments for a while too. Measured with ``bench/upload_memory.py``, that retained memory
was most of the peak of a parse.

:func:`configure` (run once per process, by the first parse) makes Arrow allocate with the
system allocator (the same glibc heap as numpy, so one allocator holds the freed memory), and
:func:`release` (called by the readers between the steps of a parse) hands the free pages of
that heap back to the system (glibc ``malloc_trim``; a no-op on another libc). Neither changes
how memory is allocated, so the rest of the process (the estimators) keeps glibc's defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
from collections.abc import Callable

import pyarrow as pa

_lock = threading.Lock()
_done = False
_trim: Callable[[int], int] | None = None


def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        fn = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None  # not glibc
    fn.argtypes = [ctypes.c_size_t]
    fn.restype = ctypes.c_int
    trim: Callable[[int], int] = fn
    return trim


def configure() -> None:
    """Apply the settings of the module docstring once per process (thread-safe)."""
    global _done, _trim
    with _lock:
        if _done:
            return
        _trim = _malloc_trim()
        pa.set_memory_pool(pa.system_memory_pool())
        _done = True


def release() -> None:
    """Return the free pages of the heap to the system (after a parse step freed columns)."""
    if _trim is not None:
        _trim(0)
