"""Memory that comes back, and collections that stay short.

glibc's allocator is told to return what the service frees:

glibc serves allocations above a threshold with their own memory maps, which
go back to the kernel when freed; but it raises that threshold after each
such free (up to 32 MB), so later large arrays come from the heap and stay
resident after they are freed, and every thread gets an arena of its own.
A service that plans on a 2048^2 map and deletes it would keep hundreds of
megabytes. Pinning the threshold, capping the arenas and trimming the heap
after each job keeps resident memory near what is in use.

Python's full garbage collection walks every tracked object: with the
service's modules, app and schemas (about 100,000 objects) one took 31 ms,
a stall of the event loop under load. Those objects live as long as the
process, so they are frozen out of the collections once start-up is done.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import gc

__all__ = ["freeze_startup_objects", "keep_memory_returnable", "release_memory"]

_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8
MMAP_THRESHOLD_BYTES = 128 * 1024
"""Allocations at least this large get a memory map of their own (glibc's default start)."""
ARENAS = 2


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """The C library this process runs on (its own symbols: no search, no subprocess)."""
    with contextlib.suppress(OSError):
        return ctypes.CDLL(None)
    return None


def keep_memory_returnable() -> None:
    """Pin glibc's mmap threshold and cap its arenas, in this process (a no-op off glibc)."""
    libc = _libc()
    if libc is not None and hasattr(libc, "mallopt"):
        libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
        libc.mallopt(_M_ARENA_MAX, ARENAS)


def release_memory() -> None:
    """Give the heap's free pages back to the kernel (glibc keeps them otherwise)."""
    libc = _libc()
    if libc is not None and hasattr(libc, "malloc_trim"):
        libc.malloc_trim(0)


def freeze_startup_objects() -> None:
    """Move every object alive now out of the garbage collector's reach (they stay alive)."""
    gc.collect()
    gc.freeze()
