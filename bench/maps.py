"""Benchmark grids: deterministic synthetic probabilistic maps, scaled real maps, start/goal pairs.

Synthetic grids (:func:`synthetic_grid`)
    ``noise = numpy.random.default_rng(seed).random((side, side))`` (uniform in
    [0, 1)), smoothed by ``scipy.ndimage.gaussian_filter(noise, sigma=side / 64)``
    (default ``mode="reflect"``, ``truncate=4``), rescaled to [0, 1] by its min
    and max, ``f``; the occupancy is ``clip((f - 0.45) * 3, 0, 1)``. So cells
    with ``f <= 0.45`` are free (p = 0), cells with ``f >= 0.45 + 1/3`` are
    obstacles (p = 1), and in between p rises linearly: blobs of obstacles with
    probabilistic rims in free space. The features scale with the side, so
    grids of different sizes look alike. The same (side, seed) always gives
    the same grid.

Real maps (:func:`real_maps`)
    turtlebot3_map and depot, ROS map_server maps read from ``shared/maps/ros``
    (next to the repository, see its SOURCES.md) with
    :func:`planner_core.mapfiles.read_map` (unknown cells -> 0.5). Each is
    scaled up by nearest-neighbour repetition by the integer factor
    ``ceil(size / max(height, width))``, so that its longer side covers
    ``size``, then cropped to at most ``size`` on each axis (centred) and padded
    to a ``size x size`` square (centred) with occupied cells (p = 1): nothing
    outside a map is known to be traversable.

Start/goal pairs (:func:`random_pairs`)
    Cells with ``p <= 0.5`` (epsilon-feasible at the default epsilon) in the
    largest 4-connected component of such cells, so that an epsilon-feasible
    path exists between them; pairs drawn with ``default_rng(seed)``, keeping
    only those at L1 distance ``>= side / 2`` (``side`` being the larger of the
    grid's height and width).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from planner_core.mapfiles import read_map

__all__ = [
    "FEASIBLE",
    "MAPS_DIR",
    "REAL_MAPS",
    "load_ros_map",
    "random_pairs",
    "real_maps",
    "scale_to_square",
    "synthetic_grid",
]

MAPS_DIR = Path(__file__).resolve().parents[2] / "shared" / "maps"
"""The shared map files (``<repo>/../shared/maps``); read in place, never copied."""

REAL_MAPS = ("turtlebot3_map", "depot")
"""ROS maps under ``MAPS_DIR / "ros"`` used by the benchmark."""

FEASIBLE = 0.5
"""Occupancy at or below which a cell may be a start or goal (the default epsilon)."""


def synthetic_grid(side: int, seed: int = 0) -> np.ndarray:
    """A ``side x side`` probabilistic occupancy grid by the recipe in the module docstring."""
    noise = np.random.default_rng(seed).random((side, side))
    field = ndimage.gaussian_filter(noise, sigma=side / 64)
    low, high = field.min(), field.max()
    field = (field - low) / (high - low)
    return np.clip((field - 0.45) * 3.0, 0.0, 1.0)


def load_ros_map(name: str) -> np.ndarray:
    """The occupancy of ``MAPS_DIR/ros/<name>.pgm`` with its YAML, row 0 at the top."""
    folder = MAPS_DIR / "ros"
    loaded = read_map((folder / f"{name}.pgm").read_bytes(), (folder / f"{name}.yaml").read_bytes())
    return loaded.occupancy


def scale_to_square(occ: np.ndarray, size: int, fill: float = 1.0) -> np.ndarray:
    """Repeat cells by ``ceil(size / max(shape))``, then crop and pad (with ``fill``) to square."""
    factor = max(1, -(-size // max(occ.shape)))
    big = np.repeat(np.repeat(occ, factor, axis=0), factor, axis=1)
    out = np.full((size, size), fill, dtype=np.float64)
    src = []
    dst = []
    for n in big.shape:
        keep = min(n, size)
        first = (n - keep) // 2
        src.append(slice(first, first + keep))
        at = (size - keep) // 2
        dst.append(slice(at, at + keep))
    out[tuple(dst)] = big[tuple(src)]
    return out


def real_maps(size: int = 1024) -> dict[str, np.ndarray]:
    """turtlebot3_map and depot, each scaled to a ``size x size`` grid."""
    return {name: scale_to_square(load_ros_map(name), size) for name in REAL_MAPS}


def random_pairs(occ: np.ndarray, n: int, seed: int = 0) -> list[tuple[tuple[int, int], ...]]:
    """``n`` far-apart start/goal pairs of connected feasible cells, deterministic.

    Returns
    -------
    list of ((row, col), (row, col))

    Raises
    ------
    ValueError
        If the grid has no feasible cell, or too few far-apart pairs turn up.
    """
    labels, count = ndimage.label(occ <= FEASIBLE)
    if count == 0:
        raise ValueError("the grid has no cell with p <= 0.5")
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    rows, cols = np.nonzero(labels == int(np.argmax(sizes)))
    min_l1 = max(occ.shape) / 2
    rng = np.random.default_rng(seed)
    pairs: list[tuple[tuple[int, int], ...]] = []
    for _ in range(1000):
        a, b = rng.integers(0, rows.size, size=(2, 4 * n))
        far = np.abs(rows[a] - rows[b]) + np.abs(cols[a] - cols[b]) >= min_l1
        for i, j in zip(a[far], b[far], strict=True):
            pairs.append(((int(rows[i]), int(cols[i])), (int(rows[j]), int(cols[j]))))
            if len(pairs) == n:
                return pairs
    raise ValueError(f"found only {len(pairs)} of {n} pairs at L1 distance >= {min_l1}")
