"""Pictures of occupancy grids: the grid as a grey PNG, for people and browsers."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

__all__ = ["occupancy_png"]

PNG_COMPRESS_LEVEL = 1
"""zlib level of the PNG: on a 4096 x 4096 grid level 1 encodes in about 0.3 s
(2.5 MB) where Pillow's default 6 takes 0.7 s (1.7 MB); the picture is made on
every request, so the faster one."""

ROWS_PER_BLOCK = 64
"""Greys are computed 64 rows at a time: whole-grid float temporaries (128 MB each
on a 4096 x 4096 grid) made the arithmetic five times slower."""


def occupancy_png(occupancy: np.ndarray) -> bytes:
    """An 8-bit grey PNG of a grid of p(occupied), one pixel per cell, row 0 at the top.

    A cell's grey is ``round(255 * (1 - p))``: p = 0 is white, p = 1 black.
    """
    grid = np.asarray(occupancy)
    if grid.ndim != 2:
        raise ValueError(f"an occupancy grid is 2-D, got shape {grid.shape}")
    height, width = grid.shape
    grey = np.empty((height, width), dtype=np.uint8)
    scratch = np.empty((min(ROWS_PER_BLOCK, height), width))
    for top in range(0, height, ROWS_PER_BLOCK):
        rows = grid[top : top + ROWS_PER_BLOCK]
        block = scratch[: len(rows)]
        np.subtract(1.0, rows, out=block)
        block *= 255.0
        np.rint(block, out=block)
        grey[top : top + ROWS_PER_BLOCK] = block
    buffer = io.BytesIO()
    Image.fromarray(grey).save(buffer, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buffer.getvalue()
