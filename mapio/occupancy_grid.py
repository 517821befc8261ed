"""``nav_msgs/OccupancyGrid`` as JSON: ``{"info": {...}, "data": [...]}``.

``data`` runs row-major from the origin cell, the bottom row first, with
values -1 (unknown) or 0..100 (percent occupied); the rows are flipped so that
row 0 is the top row, as for every map here.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from mapio.errors import InvalidValueError, MapFileError, excerpt
from mapio.frame import WorldFrame
from mapio.images import check_cells
from mapio.parsers import checked_float, checked_int

__all__ = ["occupancy_grid_values", "read_occupancy_grid_json"]


def _object(obj: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    if key not in obj:
        raise MapFileError(f"OccupancyGrid JSON: missing '{where}{key}'")
    value = obj[key]
    if not isinstance(value, dict):
        raise MapFileError(f"OccupancyGrid JSON: '{where}{key}' must be an object")
    return value


def _number(obj: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in obj:
        if default is not None:
            return default
        raise MapFileError(f"OccupancyGrid JSON: missing '{where}.{key}'")
    return checked_float(obj[key], "file", what=f"OccupancyGrid JSON: '{where}.{key}'")


def _yaw(origin: dict[str, Any]) -> float:
    if "orientation" not in origin:
        return 0.0
    q = _object(origin, "orientation", "info.origin.")
    where = "info.origin.orientation"
    qx = _number(q, "x", where, 0.0)
    qy = _number(q, "y", where, 0.0)
    qz = _number(q, "z", where, 0.0)
    qw = _number(q, "w", where, 1.0)
    if abs(qx) > 1e-6 or abs(qy) > 1e-6:
        raise MapFileError(
            f"OccupancyGrid JSON: '{where}' is not a rotation about z "
            f"(x={qx}, y={qy}); only planar maps are supported"
        )
    return math.remainder(2.0 * math.atan2(qz, qw), 2.0 * math.pi)


def read_occupancy_grid_json(
    data: bytes, unknown: float, max_cells: int | None
) -> tuple[np.ndarray, WorldFrame]:
    """The occupancy (row 0 at the top) and the world frame of an OccupancyGrid JSON."""
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise MapFileError(
            f"OccupancyGrid JSON: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    except json.JSONDecodeError as exc:
        raise MapFileError(
            f"OccupancyGrid JSON: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        ) from None
    except RecursionError:
        raise MapFileError("OccupancyGrid JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise MapFileError(f"OccupancyGrid JSON: {excerpt(str(exc))}") from None
    if not isinstance(doc, dict):
        raise MapFileError("OccupancyGrid JSON: the top level must be an object")
    info = _object(doc, "info", "")
    sizes = {}
    for key in ("width", "height"):
        if key not in info:
            raise MapFileError(f"OccupancyGrid JSON: missing 'info.{key}'")
        sizes[key] = checked_int(
            info[key], "file", what=f"OccupancyGrid JSON: 'info.{key}'", minimum=1
        )
    width, height = sizes["width"], sizes["height"]
    origin = _object(info, "origin", "info.")
    position = _object(origin, "position", "info.origin.")
    ox = _number(position, "x", "info.origin.position")
    oy = _number(position, "y", "info.origin.position")
    if "resolution" not in info:
        raise MapFileError("OccupancyGrid JSON: missing 'info.resolution'")
    try:
        frame = WorldFrame.checked(
            info["resolution"], [ox, oy, _yaw(origin)], height, width, "file"
        )
    except InvalidValueError as exc:
        raise MapFileError(f"OccupancyGrid JSON: info.{exc.reason}") from None

    if "data" not in doc:
        raise MapFileError("OccupancyGrid JSON: missing 'data'")
    values = doc["data"]
    if not isinstance(values, list):
        raise MapFileError("OccupancyGrid JSON: 'data' must be a list of integers")
    check_cells(height, width, max_cells)
    if len(values) != width * height:
        raise MapFileError(
            f"OccupancyGrid JSON: 'data' has {len(values)} values but info.width x info.height "
            f"= {width} x {height} = {width * height}"
        )
    try:
        arr = np.array(values)
    except (ValueError, TypeError, OverflowError):
        arr = np.array(values, dtype=object)
    if arr.ndim != 1 or arr.dtype.kind not in "iu":
        bad = next(
            (i for i, v in enumerate(values) if isinstance(v, bool) or not isinstance(v, int)),
            None,
        )
        shown = f"data[{bad}] = {excerpt(values[bad])}" if bad is not None else "a value"
        raise MapFileError(
            f"OccupancyGrid JSON: 'data' must hold integers in -1..100, {shown} is not one"
        )
    out_of_range = (arr < -1) | (arr > 100)
    if out_of_range.any():
        i = int(np.argmax(out_of_range))
        raise MapFileError(
            f"OccupancyGrid JSON: data[{i}] = {int(arr[i])} is outside -1..100 "
            f"(row {i // width} from the bottom, col {i % width})"
        )
    del out_of_range
    return occupancy_grid_values(arr, height, width, unknown), frame


def occupancy_grid_values(data: np.ndarray, height: int, width: int, unknown: float) -> np.ndarray:
    """OccupancyGrid values (-1 or 0..100, checked) as p(occupied), row 0 at the top.

    ``data`` runs row-major from the origin cell, the bottom row first (as in an
    OccupancyGrid and an OccupancyGridUpdate): the rows are flipped, values become
    value / 100 and -1 becomes ``unknown``.
    """
    grid = np.asarray(data).reshape(height, width)[::-1]
    occupancy = grid.astype(np.float64)
    occupancy /= 100.0
    np.copyto(occupancy, unknown, where=grid < 0)
    return occupancy
