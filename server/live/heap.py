"""The C heap's free memory given back to the system: glibc's ``malloc_trim``, for a server that lasts a course.

A classroom builds and drops pages, runs and records all day (a seat's
dashboard, a run's arrays under the spill threshold, viser's per-connection
buffers). glibc keeps what they freed in its heap, and a heap with live
blocks scattered through it does not shrink: in the 15-minute classroom
soak (``benchmarks/soak.py --classroom``) the resident memory grew by about
50 MB a minute, and one ``malloc_trim(0)`` gave 350 MB of it back.
``malloc_trim(0)`` returns the free pages anywhere in the heap (not only at
its top), so the classroom's reaper calls :func:`trim_heap` every round.

Elsewhere than glibc (macOS, musl) there is no ``malloc_trim``: nothing is done.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable

__all__ = ["trim_heap"]


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        f = ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None
    if f is not None:
        f.argtypes, f.restype = [ctypes.c_size_t], ctypes.c_int
    return f


def trim_heap() -> bool:
    """Give the heap's free pages back to the system (``malloc_trim(0)``; the GIL is released meanwhile).

    Returns:
        True if memory was given back, False if none could be or there is no glibc.
    """
    f = _malloc_trim()
    return bool(f(0)) if f is not None else False
