"""Pictures of occupancy grids: the grid as a grey PNG, for people and browsers."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

__all__ = ["occupancy_png"]

PNG_COMPRESS_LEVEL = 1
"""zlib level of the PNG: on a 4096 x 4096 grid level 1 encodes in about 0.2 s
(2.5 MB) where Pillow's default 6 takes 0.7 s (1.7 MB); the picture is made on
every request, so the faster one."""


def occupancy_png(occupancy: np.ndarray) -> bytes:
    """An 8-bit grey PNG of a grid of p(occupied), one pixel per cell, row 0 at the top.

    A cell's grey is ``round(255 * (1 - p))``: p = 0 is white, p = 1 black.
    """
    grid = np.asarray(occupancy)
    if grid.ndim != 2:
        raise ValueError(f"an occupancy grid is 2-D, got shape {grid.shape}")
    grey = 1.0 - grid
    grey *= 255.0
    grey = np.rint(grey, out=grey).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(grey).save(buffer, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buffer.getvalue()
