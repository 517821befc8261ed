"""Tables read back as plain arrays: the one check for every stored array.

Prepared maps and cost tables travel as dictionaries of named arrays
(:meth:`planner_core.PlanningMap.to_arrays`,
:meth:`planner_core.BlockCosts.to_arrays`) so that a service can write them to
files once and memory-map them into several processes. Reading them back
checks each array's dtype and shape and never copies it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from planner_core.errors import InvalidInputError

__all__ = ["patch_target", "read_only", "stored_array"]


def stored_array(
    arrays: Mapping[str, np.ndarray], name: str, dtype: type, shape: tuple[int, ...] | None
) -> np.ndarray:
    """One array of a stored map, as it is (a view, never a copy), checked and read-only."""
    array = np.asarray(arrays[name])
    if array.dtype != dtype or (shape is not None and array.shape != shape):
        raise InvalidInputError(
            "arrays", f"{name} is {array.dtype} {array.shape}, expected {np.dtype(dtype)} {shape}"
        )
    return read_only(array)


def read_only(array: np.ndarray) -> np.ndarray:
    """``array`` itself if read-only, else a read-only view of it (never a copy).

    numba compiles a kernel apart for read-only and writable arrays; a kernel that only
    reads an array gets it read-only from every caller, and is compiled once.
    """
    if not array.flags.writeable:
        return array
    view = array.view()
    view.setflags(write=False)
    return view


def patch_target(array: np.ndarray, in_place: bool) -> np.ndarray:
    """The array a patch writes: ``array`` itself made writable, or a writable copy.

    In place, the caller gives up the map the array belongs to (the service's latest
    version, which no job reads); a read-only file mapping raises ``ValueError`` here,
    before anything is written. The patch functions make their results read-only again.
    """
    if not in_place:
        return np.array(array)
    array.setflags(write=True)
    return array
