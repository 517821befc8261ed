"""NumPy ``.npy`` arrays: floats in [0, 1], booleans, or integers 0 and 1."""

from __future__ import annotations

import io

import numpy as np

from mapio.errors import MapFileError, excerpt
from mapio.images import check_cells

__all__ = ["NPY_MAGIC", "load_npy", "read_npy"]

NPY_MAGIC = b"\x93NUMPY"
"""The first bytes of every ``.npy`` file."""


def load_npy(data: bytes, max_cells: int | None) -> np.ndarray:
    """The 2-D numeric array a ``.npy`` file holds, as saved (never unpickled).

    The header is checked before any data is read: two dimensions, at least
    one cell, a boolean, integer or float dtype (no objects, which need
    pickle), at most ``max_cells`` cells. Then the data is loaded with
    ``allow_pickle=False``. The values are not checked (:func:`read_npy`
    checks them for a map).

    Raises
    ------
    MapFileError
        For a header or data that cannot be read, or an array of another shape
        or dtype (field ``file``).
    MapTooLargeError
        For an array over ``max_cells``.
    """
    fp = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fp)
        else:
            shape, _fortran, dtype = np.lib.format.read_array_header_2_0(fp)
    except Exception as exc:  # numpy raises ValueError, EOFError, SyntaxError, ...
        raise MapFileError(f".npy header: cannot be read ({excerpt(str(exc))})") from None
    if len(shape) != 2:
        raise MapFileError(f".npy: expected a 2-D array (rows, cols), got shape {shape}")
    height, width = (int(v) for v in shape)
    if height < 1 or width < 1:
        raise MapFileError(f".npy: the array of shape {shape} has no cells")
    if dtype.hasobject:
        raise MapFileError(
            ".npy: object arrays are not accepted (they need pickle); save a float, bool or "
            "integer array"
        )
    if dtype.kind not in "biuf":
        raise MapFileError(
            f".npy: dtype {dtype} is not supported; expected float in [0, 1], bool, or integers 0/1"
        )
    check_cells(height, width, max_cells)
    fp.seek(0)
    try:
        return np.load(fp, allow_pickle=False)
    except Exception as exc:
        raise MapFileError(f".npy data: corrupt or truncated ({excerpt(str(exc))})") from None


def read_npy(data: bytes, max_cells: int | None) -> np.ndarray:
    """The occupancy a ``.npy`` file holds (never unpickled), checked from its header
    (:func:`load_npy`), then its values: floats in [0, 1], booleans, or integers 0 and 1."""
    arr = load_npy(data, max_cells)
    if arr.dtype.kind == "b":
        return arr.astype(np.float64, order="C")
    if arr.dtype.kind in "iu":
        bad = (arr != 0) & (arr != 1)
        if bad.any():
            r, c = (int(v) for v in np.unravel_index(int(np.argmax(bad)), bad.shape))
            raise MapFileError(
                f".npy: an integer array must hold only 0 (free) and 1 (blocked); found "
                f"{int(arr[r, c])} at row {r}, col {c} (save probabilities as floats in [0, 1])"
            )
        return arr.astype(np.float64, order="C")
    occupancy = np.ascontiguousarray(arr, dtype=np.float64)
    finite = np.isfinite(occupancy)
    if not finite.all():
        r, c = (int(v) for v in np.unravel_index(int(np.argmin(finite)), finite.shape))
        raise MapFileError(f".npy: non-finite value {float(occupancy[r, c])} at row {r}, col {c}")
    del finite
    bad = (occupancy < 0.0) | (occupancy > 1.0)
    if bad.any():
        r, c = (int(v) for v in np.unravel_index(int(np.argmax(bad)), bad.shape))
        raise MapFileError(
            f".npy: value {float(occupancy[r, c])} at row {r}, col {c} is outside [0, 1] "
            "(values are occupancy probabilities)"
        )
    return occupancy
