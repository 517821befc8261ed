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
    the same grid. :func:`noise_grid` is the same recipe with the smoothing
    ``sigma`` given directly (``synthetic_grid`` uses ``side / 64``), for
    grids with coarser or finer features.

Real maps (:func:`real_maps`)
    turtlebot3_map and depot, ROS map_server maps read from ``shared/maps/ros``
    (next to the repository, see its SOURCES.md) with
    :func:`mapio.read_map` (unknown cells -> 0.5). Each is
    scaled up by nearest-neighbour repetition by the integer factor
    ``ceil(size / max(height, width))``, so that its longer side covers
    ``size``, then cropped to at most ``size`` on each axis (centred) and padded
    to a ``size x size`` square (centred) with occupied cells (p = 1): nothing
    outside a map is known to be traversable. :func:`crop_known` cuts a map to
    the bounding box of its known cells (p != 0.5), e.g. turtlebot3_map's
    arena out of its wide unknown margin.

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

from mapio import read_map

__all__ = [
    "FEASIBLE",
    "MAPS_DIR",
    "REAL_MAPS",
    "UNKNOWN",
    "crop_known",
    "describe_machine",
    "load_ros_map",
    "noise_grid",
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

UNKNOWN = 0.5
"""Occupancy that :func:`mapio.read_map` gives unknown cells."""


def noise_grid(side: int, seed: int, sigma: float) -> np.ndarray:
    """The recipe of the module docstring with smoothing ``sigma`` (in cells) given."""
    noise = np.random.default_rng(seed).random((side, side))
    field = ndimage.gaussian_filter(noise, sigma=sigma)
    low, high = field.min(), field.max()
    field = (field - low) / (high - low)
    return np.clip((field - 0.45) * 3.0, 0.0, 1.0)


def synthetic_grid(side: int, seed: int = 0) -> np.ndarray:
    """A ``side x side`` probabilistic occupancy grid by the recipe in the module docstring."""
    return noise_grid(side, seed, side / 64)


def load_ros_map(name: str) -> np.ndarray:
    """The occupancy of ``MAPS_DIR/ros/<name>.pgm`` with its YAML, row 0 at the top."""
    folder = MAPS_DIR / "ros"
    loaded = read_map((folder / f"{name}.pgm").read_bytes(), (folder / f"{name}.yaml").read_bytes())
    return loaded.occupancy


def crop_known(occ: np.ndarray, margin: int = 1) -> np.ndarray:
    """Crop to the bounding box of the known cells (p != 0.5), plus ``margin`` cells a side."""
    known = np.argwhere(occ != UNKNOWN)
    if known.size == 0:
        return occ
    low = np.maximum(known.min(axis=0) - margin, 0)
    high = np.minimum(known.max(axis=0) + 1 + margin, occ.shape)
    return occ[low[0] : high[0], low[1] : high[1]]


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


def random_pairs(
    occ: np.ndarray, n: int, seed: int = 0, min_l1: float | None = None
) -> list[tuple[tuple[int, int], ...]]:
    """``n`` far-apart start/goal pairs of connected feasible cells, deterministic.

    ``min_l1`` is the least L1 distance of a pair, half the longer side by
    default; 0 gives random pairs of the component.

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
    if min_l1 is None:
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


def describe_machine() -> list[str]:
    """Lines naming the machine: CPU model, cores, OS, Python and library versions, load."""
    import os
    import platform
    import subprocess

    import numba
    import scipy

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as info:
            names = [line.split(":", 1)[1] for line in info if line.startswith("model name")]
        model = names[0].strip() if names else model
    except OSError:
        pass
    lines = [
        f"machine: {model}, cpu_count={os.cpu_count()}, {platform.system()} {platform.release()}",
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"numba {numba.__version__}",
    ]
    try:
        describe = ["git", "-C", str(Path(__file__).parent), "describe", "--always", "--dirty"]
        status = ["git", "-C", str(Path(__file__).parents[1]), "status", "--short", "planner_core"]
        rev = subprocess.run(describe, capture_output=True, text=True, check=True).stdout.strip()
        changed = subprocess.run(status, capture_output=True, text=True, check=True).stdout.split()
        changed = [name for name in changed if name.endswith(".py")]
        lines.append(f"code: git {rev}" + (f", modified: {' '.join(changed)}" if changed else ""))
    except (OSError, subprocess.CalledProcessError):
        pass
    try:
        load = os.getloadavg()
        lines.append(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    return lines


class Report:
    """Prints lines and keeps them, to save the report next to the results."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, text: str = "") -> None:
        print(text, flush=True)
        self.lines.append(text)

    def save(self, path: Path) -> None:
        path.write_text("\n".join(self.lines) + "\n")
