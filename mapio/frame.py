"""The world frame of a map: metres to cells and back, as ROS map_server has them.

The origin ``(x, y, yaw)`` is the lower-left corner of the bottom-left cell; x
grows with the column and y grows upward, while rows count from the top of
the picture (row 0 is the map's highest y). So a cell's centre is
``x = ox + (col + 0.5) res`` and ``y = oy + (height - row - 0.5) res``. Only
maps with yaw 0 convert points; a map with another yaw keeps its frame for
reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapio.errors import InvalidValueError, excerpt
from mapio.parsers import checked_float

__all__ = ["MAX_ORIGIN_M", "RESOLUTION_RANGE_M", "WorldFrame", "checked_frame_values"]

RESOLUTION_RANGE_M = (1e-9, 1e6)
"""Metres per cell a frame may have: a nanometre to a thousand kilometres."""

MAX_ORIGIN_M = 1e9
"""The largest |x| or |y| of an origin, in metres (a million kilometres), so every
coordinate of a map stays a finite float."""


def checked_frame_values(
    resolution: object, origin: object, field: str
) -> tuple[float, tuple[float, float, float]]:
    """A resolution and an origin as read from an input, checked; ``field`` names the input.

    Raises
    ------
    InvalidValueError
        If the resolution is not a number in :data:`RESOLUTION_RANGE_M`, or the
        origin is not three finite numbers with |x|, |y| <= :data:`MAX_ORIGIN_M`.
    """
    low, high = RESOLUTION_RANGE_M
    res = checked_float(
        resolution,
        field,
        what="resolution (metres per cell)",
        minimum=low,
        maximum=high,
        text_allowed=True,
    )
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise InvalidValueError(
            field, f"origin must be a list of 3 numbers [x, y, yaw], got {excerpt(origin)}"
        )
    x, y = (
        checked_float(
            value,
            field,
            what=f"origin {name}",
            minimum=-MAX_ORIGIN_M,
            maximum=MAX_ORIGIN_M,
            text_allowed=True,
        )
        for name, value in zip("xy", origin[:2], strict=True)
    )
    yaw = checked_float(origin[2], field, what="origin yaw", text_allowed=True)
    return res, (x, y, yaw)


@dataclass(frozen=True)
class WorldFrame:
    """A map's resolution and origin, and its size in cells.

    Build one with :meth:`checked`, which refuses values no map has.

    Attributes
    ----------
    resolution : float
        Metres per cell.
    origin : tuple of float
        ``(x, y, yaw)``: metres, metres, radians.
    height, width : int
        Rows and columns of the map.
    """

    resolution: float
    origin: tuple[float, float, float]
    height: int
    width: int

    @classmethod
    def checked(
        cls, resolution: object, origin: object, height: int, width: int, field: str
    ) -> WorldFrame:
        """A frame from values read from an input; ``field`` names that input in errors.

        Raises
        ------
        InvalidValueError
            As :func:`checked_frame_values`.
        """
        res, xyyaw = checked_frame_values(resolution, origin, field)
        return cls(resolution=res, origin=xyyaw, height=height, width=width)

    @property
    def converts_points(self) -> bool:
        """Whether points in metres map to cells (only for yaw 0)."""
        return self.origin[2] == 0.0

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the map, in metres (yaw 0)."""
        ox, oy, _ = self.origin
        return ox, ox + self.width * self.resolution, oy, oy + self.height * self.resolution

    def cell_centre(self, row: int, col: int) -> tuple[float, float]:
        """``(x, y)`` of a cell's centre."""
        ox, oy, _ = self.origin
        return ox + (col + 0.5) * self.resolution, oy + (self.height - row - 0.5) * self.resolution

    def to_cell(self, x: float, y: float) -> tuple[int, int] | None:
        """The ``(row, col)`` of the cell holding a point, or None when it is off the map.

        Inverse of :meth:`cell_centre` by flooring: ``col = floor((x - ox) / res)``,
        ``row = height - 1 - floor((y - oy) / res)``; a cell owns its left and
        bottom edges. Points need a frame with yaw 0 (:attr:`converts_points`).
        """
        if not self.converts_points:
            raise ValueError("points convert to cells only on a frame with yaw 0")
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        ox, oy, _ = self.origin
        col = (x - ox) / self.resolution
        up = (y - oy) / self.resolution
        if not (0.0 <= col < self.width and 0.0 <= up < self.height):
            return None
        return self.height - 1 - math.floor(up), math.floor(col)

    def block_centres(
        self, rows: np.ndarray, cols: np.ndarray, sizes: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centres of blocks ``(row, col, size)``, clipped to the map: the centre of each
        block's part inside the map, so a block over padding still centres on the map.

        ``x = ox + (col + min(col + size, width)) / 2 res``,
        ``y = oy + (height - (row + min(row + size, height)) / 2) res``; for a cell
        that is :meth:`cell_centre`.
        """
        ox, oy, _ = self.origin
        col_end = np.minimum(cols + sizes, self.width)
        row_end = np.minimum(rows + sizes, self.height)
        x = ox + (cols + col_end) / 2.0 * self.resolution
        y = oy + (self.height - (rows + row_end) / 2.0) * self.resolution
        return x, y
