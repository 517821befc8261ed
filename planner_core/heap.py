"""The one priority queue every search uses: a binary min-heap in plain arrays.

A heap is two arrays and a size: ``keys`` of shape (capacity, 2), compared
lexicographically (major first), and ``items`` of shape (capacity,), the
vertex each row carries. Searches push far more often than the heap grows,
so pushing never reallocates: before an expansion that may push ``n`` rows
a search checks ``size + n <= items.shape[0]`` and, only when it fails,
calls :func:`heap_reserve` and keeps the arrays it returns (rebinding arrays
costs reference counting, which a check per expansion avoids). Keys and items
are int64: path costs are exact integers (:class:`planner_core.costs.BlockCosts`).

The kernels are compiled with numba and inlined into the searches.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["heap_empty", "heap_pop", "heap_push", "heap_reserve"]


@numba.njit(cache=True)
def heap_empty(capacity: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Fresh ``keys`` and ``items`` arrays for a heap of size 0 (from Python or a kernel)."""
    return np.empty((capacity, 2), dtype=np.int64), np.empty(capacity, dtype=np.int64)


@numba.njit(cache=True, inline="always")
def _below(a_major: int, a_minor: int, b_major: int, b_minor: int) -> bool:
    return a_major < b_major or (a_major == b_major and a_minor < b_minor)


@numba.njit(cache=True)
def heap_reserve(keys: np.ndarray, items: np.ndarray, size: int, extra: int):
    """The heap's arrays with room for ``extra`` more rows: the same arrays, or twice as large."""
    if size + extra <= items.shape[0]:
        return keys, items
    capacity = max(2 * items.shape[0], size + extra)
    grown_keys = np.empty((capacity, 2), dtype=np.int64)
    grown_items = np.empty(capacity, dtype=np.int64)
    for i in range(size):  # loops, not slices: an array-to-array slice costs seconds to compile
        grown_keys[i, 0] = keys[i, 0]
        grown_keys[i, 1] = keys[i, 1]
        grown_items[i] = items[i]
    return grown_keys, grown_items


ARITY = 4
"""Children per row: a 4-ary heap is half as deep as a binary one, and its four children
share a cache line or two."""


@numba.njit(cache=True, inline="always")
def heap_push(keys: np.ndarray, items: np.ndarray, size: int, major: int, minor: int, item: int):
    """Push a row (room reserved by :func:`heap_reserve`); return the new size."""
    i = size
    while i > 0:  # sift up
        parent = (i - 1) // ARITY
        if not _below(major, minor, keys[parent, 0], keys[parent, 1]):
            break
        keys[i, 0] = keys[parent, 0]
        keys[i, 1] = keys[parent, 1]
        items[i] = items[parent]
        i = parent
    keys[i, 0] = major
    keys[i, 1] = minor
    items[i] = item
    return size + 1


@numba.njit(cache=True, inline="always")
def heap_pop(keys: np.ndarray, items: np.ndarray, size: int):
    """Pop the smallest row; return ``major, minor, item`` and the new size."""
    major, minor, item = keys[0, 0], keys[0, 1], items[0]
    size -= 1
    if size > 0:  # sift the last row down from the root
        last_major, last_minor, last_item = keys[size, 0], keys[size, 1], items[size]
        i = 0
        while True:
            first = ARITY * i + 1
            if first >= size:
                break
            child = first
            for other in range(first + 1, min(first + ARITY, size)):
                if _below(keys[other, 0], keys[other, 1], keys[child, 0], keys[child, 1]):
                    child = other
            if not _below(keys[child, 0], keys[child, 1], last_major, last_minor):
                break
            keys[i, 0] = keys[child, 0]
            keys[i, 1] = keys[child, 1]
            items[i] = items[child]
            i = child
        keys[i, 0] = last_major
        keys[i, 1] = last_minor
        items[i] = last_item
    return major, minor, item, size
