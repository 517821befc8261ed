"""A plan as a picture: the map in grey, the tree's coarse leaves outlined, the path on top.

Used by ``qtree-planner plan --out``; the grey map is :func:`mapio.render.occupancy_png`.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageDraw

from mapio.render import occupancy_png

__all__ = ["MAX_SIDE_PX", "plan_png"]

MAX_SIDE_PX = 1024
"""Cells are drawn as squares of whole pixels, as many as keep the picture's longer side
within this (one pixel per cell for maps larger than it)."""

LEAF_OUTLINE = (70, 130, 220, 255)
PATH_FILL = (230, 60, 40, 110)
PATH_LINE = (200, 20, 20, 255)
START_COLOUR = (20, 160, 60, 255)
GOAL_COLOUR = (120, 40, 200, 255)


def _real_rects(blocks: np.ndarray, height: int, width: int, scale: int) -> np.ndarray:
    """Pixel rectangles ``(left, top, right, bottom)`` (inclusive) of blocks' real parts."""
    rows, cols, sizes = (blocks[:, i].astype(np.int64) for i in range(3))
    bottom = np.minimum(rows + sizes, height)
    right = np.minimum(cols + sizes, width)
    return np.stack([cols * scale, rows * scale, right * scale - 1, bottom * scale - 1], axis=1)


def plan_png(
    occupancy: np.ndarray,
    path: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    leaves: np.ndarray | None = None,
) -> bytes:
    """A PNG of a plan.

    Parameters
    ----------
    occupancy : ndarray, shape (height, width)
        The map's p(occupied), drawn in grey (white free, black occupied).
    path : ndarray of int, shape (n, 3)
        The path's blocks ``(row, col, size)``, start first: tinted and
        outlined, and a line drawn from the start cell through the centres of
        the blocks between to the goal cell.
    start, goal : tuple of int
        The start and goal cells ``(row, col)``, marked.
    leaves : ndarray of int, shape (k, 3), optional
        The leaves of the tree the path was planned on; those larger than a
        cell are outlined (on T_W there are none).

    Returns
    -------
    bytes
        An RGB PNG, a square of whole pixels per cell (:data:`MAX_SIDE_PX`).
    """
    height, width = occupancy.shape
    scale = max(1, MAX_SIDE_PX // max(height, width))
    with Image.open(io.BytesIO(occupancy_png(occupancy))) as grey:
        picture = grey.convert("RGBA").resize((width * scale, height * scale), Image.NEAREST)
    overlay = Image.new("RGBA", picture.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    if leaves is not None and len(leaves):
        outlines = _real_rects(leaves, height, width, scale)
        pixels = (outlines[:, 2] - outlines[:, 0] + 1) * (outlines[:, 3] - outlines[:, 1] + 1)
        for rect in outlines[pixels > scale * scale].tolist():
            draw.rectangle(rect, outline=LEAF_OUTLINE)
    rects = _real_rects(path, height, width, scale)
    for rect in rects.tolist():
        draw.rectangle(rect, fill=PATH_FILL, outline=PATH_LINE if scale > 2 else None)
    centres = np.stack([rects[:, 0] + rects[:, 2] + 1, rects[:, 1] + rects[:, 3] + 1], axis=1) / 2
    ends = [((col + 0.5) * scale, (row + 0.5) * scale) for row, col in (start, goal)]
    points = [ends[0], *(tuple(point) for point in centres[1:-1].tolist()), ends[1]]
    draw.line(points, fill=PATH_LINE, width=max(1, scale // 3))
    radius = max(2, scale)
    for (x, y), colour in zip(ends, (START_COLOUR, GOAL_COLOUR), strict=True):
        draw.ellipse((x - radius, y - radius, x + radius, y + radius), fill=colour)
    buffer = io.BytesIO()
    Image.alpha_composite(picture, overlay).convert("RGB").save(buffer, format="PNG")
    return buffer.getvalue()
