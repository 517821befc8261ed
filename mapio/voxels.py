"""3-D voxel maps held sparsely: cubes of voxels with one probability each, the rest a default.

A voxel map can describe a huge box of which little is known or blocked (Moving AI's
``A1.3dmap`` is 896 x 390 x 255 = 89 M voxels, 123 k of them blocked), so nothing
here holds one value per voxel of the box: a :class:`VoxelMap` is a list of aligned
cubes ("blocks") and the probability of everything else. Only :meth:`VoxelMap.dense`
builds the dense array, and only for maps the caller says are small enough.

Blocks
    Row ``(x, y, z, log2_side)`` of :attr:`VoxelMap.blocks` is the cube of side
    ``s = 2**log2_side`` voxels whose lowest corner is voxel ``(x, y, z)``; ``x``,
    ``y``, ``z`` are multiples of ``s`` (the cube is aligned, as an octree's node
    is). Aligned cubes either nest or are disjoint, and a map's blocks never
    overlap: every reader gives disjoint blocks (OctoMap leaves partition what the
    tree knows; a ``.3dmap`` voxel listed twice is one block), :class:`VoxelMap`
    refuses overlapping ones, and :func:`disjoint_blocks` turns cubes that may
    repeat or nest into disjoint ones. Blocks are kept in Morton (z-order) order of
    their lowest corner: a cube of side ``2**k`` is then the run of ``8**k`` Morton
    codes from its corner's, so that check is one pass and a point query one binary
    search.

The box
    A block starts inside the map's ``shape``; it may reach past the far faces
    (``x + s > X``), and then only its part inside the box belongs to the map:
    :func:`clipped_extents` is the one place that cuts blocks to the box. No reader
    in :mod:`mapio` makes such blocks (the OctoMap box ends where its last leaf
    ends, and ``.3dmap`` voxels are single voxels); maps built by callers may have
    them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from mapio.errors import InvalidValueError, VoxelMapTooLargeError, excerpt
from mapio.frame import MAX_ORIGIN_M, RESOLUTION_RANGE_M
from mapio.parsers import checked_float, checked_int

__all__ = [
    "MAX_AXIS_VOXELS",
    "MAX_LOG2_SIDE",
    "OCCUPIED_ABOVE",
    "OCTANT_OFFSETS",
    "VOXEL_FORMATS",
    "VoxelCounts",
    "VoxelFrame",
    "VoxelMap",
    "clipped_extents",
    "disjoint_blocks",
    "morton_codes",
    "table_blocks",
    "table_shape",
]

VOXEL_FORMATS = ("movingai3d", "octomap_ot", "octomap_bt")
"""The values of :attr:`VoxelMap.source_format`."""

MAX_LOG2_SIDE = 20
"""The largest ``log2_side`` of a block."""

MAX_AXIS_VOXELS = 2**MAX_LOG2_SIDE
"""The most voxels a map has along one axis (1,048,576; OctoMap's key space has 65,536).

So a box has at most 2**60 voxels, its counts and Morton codes fit in int64, and a
header naming a larger size is refused however the caller's limits are set.
"""

OCCUPIED_ABOVE = 0.5
"""A voxel whose probability exceeds this counts as blocked (:meth:`VoxelMap.count_voxels`).

It matches the service's default epsilon: a voxel at exactly 0.5 (unknown) stays
traversable there. OctoMap's own ``isNodeOccupied`` counts 0.5 as occupied.
"""

_SPREAD_MASKS = (
    (32, 0x1F00000000FFFF),
    (16, 0x1F0000FF0000FF),
    (8, 0x100F00F00F00F00F),
    (4, 0x10C30C30C30C30C3),
    (2, 0x1249249249249249),
)
OCTANT_OFFSETS = np.array([[o & 1, (o >> 1) & 1, (o >> 2) & 1] for o in range(8)], dtype=np.int64)
"""Row ``o``: which half of x, y, z child ``o`` of an octree node takes (OctoMap's child order)."""


def _spread_bits(values: np.ndarray) -> np.ndarray:
    """Each value's 21 low bits moved to bits 0, 3, 6, ... (as uint64), in place on one copy."""
    spread = values.astype(np.uint64)
    spread &= np.uint64(0x1FFFFF)
    shifted = np.empty_like(spread)
    for shift, mask in _SPREAD_MASKS:
        np.left_shift(spread, np.uint64(shift), out=shifted)
        spread |= shifted
        spread &= np.uint64(mask)
    return spread


def morton_codes(xyz: np.ndarray) -> np.ndarray:
    """The Morton (z-order) codes of voxels ``(x, y, z)``, each below :data:`MAX_AXIS_VOXELS`.

    Bit ``3b`` of a code is bit ``b`` of ``x``, bit ``3b + 1`` that of ``y``, bit
    ``3b + 2`` that of ``z``: the child order of OctoMap's octree, so the aligned cube
    of side ``2**k`` at ``(x, y, z)`` covers the codes ``[code, code + 8**k)``.

    Parameters
    ----------
    xyz : ndarray of int, shape (n, 3)

    Returns
    -------
    ndarray of int64, shape (n,)
    """
    xyz = np.asarray(xyz)
    codes = _spread_bits(xyz[:, 0])
    for axis in (1, 2):
        bits = _spread_bits(xyz[:, axis])
        bits <<= np.uint64(axis)
        codes |= bits
    return codes.view(np.int64)  # below 2**60


def _cube_voxels(log2_side: np.ndarray) -> np.ndarray:
    """``8**log2_side``: the voxels of each cube, and the Morton codes it spans (int64)."""
    return np.left_shift(np.int64(1), 3 * log2_side.astype(np.int64))


def clipped_extents(
    blocks: np.ndarray, shape: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """The voxels of each block inside the box: ``lo <= (x, y, z) < hi`` per axis.

    The one place blocks are cut to a map's box (a block may reach past its far
    faces, see the module's notes).

    Parameters
    ----------
    blocks : ndarray of int64, shape (n, 4)
        Rows ``(x, y, z, log2_side)``.
    shape : tuple of int
        ``(X, Y, Z)``.

    Returns
    -------
    lo, hi : ndarray of int64, shape (n, 3)
        ``lo`` is the block's lowest corner, ``hi = min(lo + side, shape)``.
    """
    lo = blocks[:, :3]
    side = np.left_shift(np.int64(1), blocks[:, 3])
    hi = np.minimum(lo + side[:, None], np.asarray(shape, dtype=np.int64))
    return lo, hi


def _check_blocks(blocks: np.ndarray, probabilities: np.ndarray, name: str) -> None:
    """Refuse arrays that are not blocks: wrong dtype or shape, unaligned, out of range."""
    if not (isinstance(blocks, np.ndarray) and blocks.dtype == np.int64 and blocks.ndim == 2):
        raise ValueError(f"{name}: blocks must be an int64 array of shape (n, 4)")
    if blocks.shape[1] != 4:
        raise ValueError(f"{name}: blocks must have 4 columns (x, y, z, log2_side)")
    if not (
        isinstance(probabilities, np.ndarray)
        and probabilities.dtype == np.float64
        and probabilities.shape == (blocks.shape[0],)
    ):
        raise ValueError(f"{name}: probabilities must be float64 of shape ({blocks.shape[0]},)")
    log2_side = blocks[:, 3]
    if log2_side.min(initial=0) < 0 or log2_side.max(initial=0) > MAX_LOG2_SIDE:
        raise ValueError(f"{name}: log2_side must be in [0, {MAX_LOG2_SIDE}]")
    side_bits = np.left_shift(np.int64(1), log2_side)
    side_bits -= 1
    for axis in range(3):
        corner = blocks[:, axis]
        if corner.min(initial=0) < 0 or corner.max(initial=0) >= MAX_AXIS_VOXELS:
            raise ValueError(f"{name}: block corners must be in [0, {MAX_AXIS_VOXELS})")
        if (corner & side_bits).any():
            raise ValueError(f"{name}: every block's corner must be a multiple of its side")
    in_range = (probabilities >= 0) & (probabilities <= 1)  # False for NaN
    if not in_range.all():
        raise ValueError(f"{name}: probabilities must be in [0, 1]")


class VoxelCounts(NamedTuple):
    """Voxels of a map's box: blocked (p above :data:`OCCUPIED_ABOVE`), in a block, in all."""

    blocked: int
    in_blocks: int
    total: int


@dataclass(frozen=True)
class VoxelFrame:
    """Where a voxel map lies in the world: metres per voxel, and the corner of voxel (0, 0, 0).

    Voxel ``(i, j, k)`` is the cube ``origin + [i, i + 1) * resolution`` (per axis);
    its centre is ``origin + (i + 0.5) * resolution``. Build one with :meth:`checked`,
    which refuses values no map has.

    Attributes
    ----------
    resolution : float
        Metres per voxel edge, in :data:`mapio.frame.RESOLUTION_RANGE_M`.
    origin : tuple of float
        ``(x, y, z)`` in metres of voxel (0, 0, 0)'s lowest corner, each at most
        :data:`mapio.frame.MAX_ORIGIN_M` in magnitude.
    shape : tuple of int
        ``(X, Y, Z)`` voxels.
    """

    resolution: float
    origin: tuple[float, float, float]
    shape: tuple[int, int, int]

    @classmethod
    def checked(cls, resolution: object, origin: object, shape: object, field: str) -> VoxelFrame:
        """A frame from values read from an input; ``field`` names that input in errors.

        Raises
        ------
        InvalidValueError
            If the resolution is not a positive finite number in
            :data:`~mapio.frame.RESOLUTION_RANGE_M`, the origin not three finite numbers
            within :data:`~mapio.frame.MAX_ORIGIN_M`, or the shape not three sizes in
            ``[1, MAX_AXIS_VOXELS]``.
        """
        low, high = RESOLUTION_RANGE_M
        res = checked_float(
            resolution, field, what="resolution (metres per voxel)", minimum=low, maximum=high
        )
        if not isinstance(origin, list | tuple) or len(origin) != 3:
            raise InvalidValueError(
                field, f"origin must be 3 numbers (x, y, z), got {excerpt(origin)}"
            )
        x, y, z = (
            checked_float(
                value, field, what=f"origin {axis}", minimum=-MAX_ORIGIN_M, maximum=MAX_ORIGIN_M
            )
            for axis, value in zip("xyz", origin, strict=True)
        )
        return cls(resolution=res, origin=(x, y, z), shape=_checked_shape(shape, field))

    @property
    def extent(self) -> tuple[float, float, float, float, float, float]:
        """``(x_min, x_max, y_min, y_max, z_min, z_max)`` of the box, in metres."""
        (ox, oy, oz), (X, Y, Z), res = self.origin, self.shape, self.resolution
        return ox, ox + X * res, oy, oy + Y * res, oz, oz + Z * res

    def voxel_centre(self, i: int, j: int, k: int) -> tuple[float, float, float]:
        """``(x, y, z)`` in metres of voxel ``(i, j, k)``'s centre."""
        (ox, oy, oz), res = self.origin, self.resolution
        return ox + (i + 0.5) * res, oy + (j + 0.5) * res, oz + (k + 0.5) * res

    def block_centres(self, blocks: np.ndarray) -> np.ndarray:
        """Metres ``(x, y, z)`` of the centre of each block's part inside the box.

        Parameters
        ----------
        blocks : ndarray of int, shape (n, 4)
            Rows ``(i, j, k, side)``: a block's lowest voxel and its side in voxels.

        Returns
        -------
        ndarray of float64, shape (n, 3)
        """
        blocks = np.asarray(blocks, dtype=np.int64).reshape(-1, 4)
        lo = blocks[:, :3]
        hi = np.minimum(lo + blocks[:, 3:], np.asarray(self.shape, dtype=np.int64))
        return np.asarray(self.origin) + (lo + hi) * (0.5 * self.resolution)

    def to_voxel(self, x: float, y: float, z: float) -> tuple[int, int, int] | None:
        """The voxel ``(i, j, k)`` holding a point in metres, or None when it is outside the box.

        Inverse of :meth:`voxel_centre` by flooring, ``i = floor((x - ox) / res)``: a
        voxel owns its lower faces. Non-finite coordinates are outside.
        """
        index = []
        for value, low, size in zip((x, y, z), self.origin, self.shape, strict=True):
            if not math.isfinite(value):
                return None
            steps = (value - low) / self.resolution
            if not 0.0 <= steps < size:
                return None
            index.append(math.floor(steps))
        return index[0], index[1], index[2]


def _checked_shape(shape: object, field: str) -> tuple[int, int, int]:
    if not isinstance(shape, list | tuple) or len(shape) != 3:
        raise InvalidValueError(field, f"shape must be 3 sizes (X, Y, Z), got {excerpt(shape)}")
    X, Y, Z = (
        checked_int(
            int(size) if isinstance(size, np.integer) else size,
            field,
            what=f"shape {axis}",
            minimum=1,
            maximum=MAX_AXIS_VOXELS,
        )
        for axis, size in zip("XYZ", shape, strict=True)
    )
    return X, Y, Z


@dataclass(frozen=True)
class VoxelMap:
    """A 3-D probabilistic occupancy map held as disjoint aligned cubes (see the module's notes).

    Construction checks the invariants in one vectorised pass over the blocks (no
    pass over the box) and makes the arrays read-only.

    Attributes
    ----------
    shape : tuple of int
        ``(X, Y, Z)`` voxels of the stored volume; voxel ``(x, y, z)`` has
        ``0 <= x < X`` and so on.
    blocks : ndarray of int64, shape (n, 4)
        Rows ``(x, y, z, log2_side)``: the cube of side ``2**log2_side`` whose lowest
        voxel is ``(x, y, z)``, a multiple of the side, inside the box; disjoint, in
        Morton order of ``(x, y, z)`` (:func:`morton_codes`).
    probabilities : ndarray of float64, shape (n,)
        p(occupied) of every voxel of each block, in ``[0, 1]``.
    default : float
        p(occupied) of every voxel no block covers: 0.0 for ``.3dmap`` (unlisted
        voxels are free), the caller's ``unknown`` for OctoMap space the tree never
        observed.
    frame : VoxelFrame or None
        Resolution and origin, for formats that have them (OctoMap).
    source_format : str
        One of :data:`VOXEL_FORMATS`.
    """

    shape: tuple[int, int, int]
    blocks: np.ndarray
    probabilities: np.ndarray
    default: float
    frame: VoxelFrame | None
    source_format: str

    def __post_init__(self) -> None:
        try:
            shape = _checked_shape(self.shape, "shape")
            default = checked_float(self.default, "default", minimum=0.0, maximum=1.0)
        except InvalidValueError as exc:
            raise ValueError(f"VoxelMap: {exc.reason}") from None
        object.__setattr__(self, "shape", shape)  # plain ints and float, however given
        object.__setattr__(self, "default", default)
        _check_blocks(self.blocks, self.probabilities, "VoxelMap")
        if any(self.blocks[:, a].max(initial=0) >= size for a, size in enumerate(shape)):
            raise ValueError("VoxelMap: every block must start inside the shape")
        starts = morton_codes(self.blocks[:, :3])
        ends = starts + _cube_voxels(self.blocks[:, 3])
        if (starts[1:] < ends[:-1]).any():
            raise ValueError(
                "VoxelMap: blocks must be disjoint and in Morton order (see disjoint_blocks)"
            )
        if self.frame is not None and tuple(self.frame.shape) != tuple(self.shape):
            raise ValueError("VoxelMap: the frame's shape differs from the map's")
        if self.source_format not in VOXEL_FORMATS:
            raise ValueError(f"VoxelMap: source_format must be one of {VOXEL_FORMATS}")
        self.blocks.flags.writeable = False
        self.probabilities.flags.writeable = False

    @property
    def total_voxels(self) -> int:
        """``X * Y * Z``: the voxels of the box."""
        X, Y, Z = self.shape
        return X * Y * Z

    def block_volumes(self) -> np.ndarray:
        """The voxels of each block inside the box (int64, exact: a box has <= 2**60)."""
        lo, hi = clipped_extents(self.blocks, self.shape)
        return np.prod(hi - lo, axis=1)

    def count_voxels(self, occupied_above: float = OCCUPIED_ABOVE) -> VoxelCounts:
        """How many of the box's voxels are blocked, covered by a block, and there are.

        A voxel is blocked when its probability exceeds ``occupied_above`` (voxels
        no block covers count by :attr:`default`).
        """
        volumes = self.block_volumes()
        in_blocks = int(volumes.sum())
        blocked = int(volumes[self.probabilities > occupied_above].sum())
        if self.default > occupied_above:
            blocked += self.total_voxels - in_blocks
        return VoxelCounts(blocked=blocked, in_blocks=in_blocks, total=self.total_voxels)

    def mixed_tiles(self, log2_side: int) -> tuple[int, int]:
        """Of the box's aligned tiles of side ``2**log2_side``, how many hold more than one value,
        and how many there are.

        A tile of one value is one octree node whatever its size; only the others need
        their voxels. Blocks no smaller than a tile hold whole tiles (aligned cubes nest),
        so only the smaller ones are looked at: they are runs of one tile each in Morton
        order. A tile is mixed when its blocks differ in probability, or when they leave
        part of it (clipped to the box) to a different default. One pass over the blocks.

        Parameters
        ----------
        log2_side : int
            In ``[0, MAX_LOG2_SIDE]``.

        Returns
        -------
        mixed, tiles : int
        """
        if not 0 <= log2_side <= MAX_LOG2_SIDE:
            raise ValueError(f"mixed_tiles: log2_side must be in [0, {MAX_LOG2_SIDE}]")
        side = 1 << log2_side
        tiles = math.prod(-(-n // side) for n in self.shape)
        small = np.flatnonzero(self.blocks[:, 3] < log2_side)
        if not len(small):
            return 0, tiles
        blocks, p = self.blocks[small], self.probabilities[small]
        tile_of = morton_codes(blocks[:, :3]) >> (3 * log2_side)
        first = np.flatnonzero(np.concatenate(([True], tile_of[1:] != tile_of[:-1])))
        covered = np.add.reduceat(self.block_volumes()[small], first)
        corner = blocks[first, :3] & ~np.int64(side - 1)
        room = np.prod(np.minimum(corner + side, self.shape) - corner, axis=1)
        least, most = np.minimum.reduceat(p, first), np.maximum.reduceat(p, first)
        mixed = (least != most) | ((covered < room) & (least != self.default))
        return int(np.count_nonzero(mixed)), tiles

    def probability_at(self, voxels: np.ndarray) -> np.ndarray:
        """p(occupied) of voxels ``(x, y, z)`` inside the box, from the blocks or the default.

        One binary search per voxel over the Morton-ordered blocks.

        Parameters
        ----------
        voxels : ndarray of int, shape (m, 3)

        Returns
        -------
        ndarray of float64, shape (m,)

        Raises
        ------
        ValueError
            If a voxel is outside the box.
        """
        voxels = np.asarray(voxels, dtype=np.int64).reshape(-1, 3)
        if ((voxels < 0) | (voxels >= np.asarray(self.shape, dtype=np.int64))).any():
            raise ValueError("probability_at: every voxel must be inside the map's shape")
        if not len(self.blocks):
            return np.full(len(voxels), self.default)
        codes = morton_codes(voxels)
        starts = morton_codes(self.blocks[:, :3])
        # The block holding a voxel, if any, is the last one starting at or before it.
        candidate = np.searchsorted(starts, codes, side="right") - 1
        safe = np.maximum(candidate, 0)
        span = _cube_voxels(np.take(self.blocks[:, 3], safe))
        inside = (candidate >= 0) & (codes < starts[safe] + span)
        return np.where(inside, self.probabilities[safe], self.default)

    def dense(self, max_voxels: int) -> np.ndarray:
        """The dense float64 array ``p[x, y, z]`` of the box, for maps of at most ``max_voxels``.

        Built from the blocks in vectorised passes: each block's number is written
        at its eight clipped corners with alternating signs, and three cumulative
        sums turn that into the number of the block covering each voxel (exact in
        integers, as blocks are disjoint). Peak memory is about 16 bytes per voxel.

        Raises
        ------
        VoxelMapTooLargeError
            If the box has more than ``max_voxels`` voxels (nothing is allocated).
        """
        total = self.total_voxels
        if total > max_voxels:
            raise VoxelMapTooLargeError("max_voxels", total, max_voxels, shape=self.shape)
        X, Y, Z = self.shape
        lo, hi = clipped_extents(self.blocks, self.shape)
        owner = np.zeros((X + 1, Y + 1, Z + 1), dtype=np.int64)
        numbers = np.arange(1, len(self.blocks) + 1, dtype=np.int64)
        for corner in range(8):
            ends = [hi[:, a] if (corner >> a) & 1 else lo[:, a] for a in range(3)]
            sign = -1 if bin(corner).count("1") % 2 else 1
            np.add.at(owner, (ends[0], ends[1], ends[2]), sign * numbers)
        for axis in range(3):
            np.cumsum(owner, axis=axis, out=owner)
        lookup = np.concatenate(([self.default], self.probabilities))
        return lookup[owner[:X, :Y, :Z]]

    def to_table(self) -> np.ndarray:
        """The map's content as one float64 array of shape (1 + n, 5), for a store.

        Row 0 is ``(X, Y, Z, -1, default)``, then a row ``(x, y, z, log2_side, p)`` per
        block: integers below 2**21 are exact in float64. :meth:`from_table` reads it back;
        the frame and the source format are not in it.
        """
        table = np.empty((1 + len(self.blocks), 5), dtype=np.float64)
        table[0] = (*self.shape, -1.0, self.default)
        table[1:, :4] = self.blocks
        table[1:, 4] = self.probabilities
        return table

    @classmethod
    def from_table(
        cls, table: np.ndarray, frame: VoxelFrame | None, source_format: str
    ) -> VoxelMap:
        """The map :meth:`to_table` wrote, with its frame and source format.

        Raises
        ------
        ValueError
            If ``table`` is not such an array (:func:`table_blocks`), or its blocks are not
            a map's.
        """
        shape, blocks, probabilities, default = table_blocks(table)
        return cls(shape, blocks, probabilities, default, frame, source_format)

    def merged(self) -> VoxelMap:
        """The same map with every full aligned group of 8 equal-p sibling blocks made one block.

        Repeated up the levels (a merged cube may merge again), one sort per level;
        the voxels' probabilities are unchanged. A ``.3dmap``'s solid regions shrink
        to few blocks; an OctoMap file's leaves are already pruned this way.
        """
        xyz = self.blocks[:, :3]
        level = self.blocks[:, 3]
        prob = self.probabilities
        for log2_side in range(MAX_LOG2_SIDE):
            at = np.flatnonzero(level == log2_side)
            if len(at) < 8:
                continue
            parent = morton_codes(np.take(xyz, at, axis=0)) >> (3 * (log2_side + 1))
            order = np.lexsort((prob[at], parent))
            parent, group_p = parent[order], prob[at][order]
            # A run of 8 equal (parent, p) is the 8 distinct octants: blocks are disjoint.
            same_as_next = (parent[1:] == parent[:-1]) & (group_p[1:] == group_p[:-1])
            run_start = np.flatnonzero(np.concatenate(([True], ~same_as_next)))
            run_length = np.diff(np.concatenate((run_start, [len(parent)])))
            full = run_start[run_length == 8]
            if not len(full):
                continue
            sorted_at = at[order]
            members = sorted_at[(full[:, None] + np.arange(8)).ravel()]
            first = sorted_at[full]
            keep = np.ones(len(level), dtype=bool)
            keep[members] = False
            parent_side_mask = ~np.int64((1 << (log2_side + 1)) - 1)
            xyz = np.concatenate((xyz[keep], np.take(xyz, first, axis=0) & parent_side_mask))
            level = np.concatenate((level[keep], np.full(len(first), log2_side + 1)))
            prob = np.concatenate((prob[keep], prob[first]))
        blocks, probabilities = _in_morton_order(xyz, level, prob)
        return replace(self, blocks=blocks, probabilities=probabilities)


def table_blocks(
    table: np.ndarray,
) -> tuple[tuple[int, int, int], np.ndarray, np.ndarray, float]:
    """A :meth:`VoxelMap.to_table` array's shape, blocks, probabilities and default.

    Raises
    ------
    ValueError
        If ``table`` is not float64 of shape (1 + n, 5) with the header row
        ``(X, Y, Z, -1, default)`` and integer corners and sides.
    """
    shape = table_shape(table)
    integral = table[1:, :4]
    if not np.array_equal(integral, np.trunc(integral)):
        raise ValueError("a voxel table's block corners and sides must be integers")
    return shape, integral.astype(np.int64), table[1:, 4].copy(), float(table[0, 4])


def table_shape(table: np.ndarray) -> tuple[int, int, int]:
    """The box ``(X, Y, Z)`` of a :meth:`VoxelMap.to_table` array, from its header row.

    Raises
    ------
    ValueError
        If ``table`` is not float64 of shape (1 + n, 5) whose row 0 is
        ``(X, Y, Z, -1, default)`` with ``X, Y, Z`` integers.
    """
    table = np.asarray(table)
    if table.dtype != np.float64 or table.ndim != 2 or table.shape[1] != 5 or not len(table):
        raise ValueError("a voxel table is a float64 array of shape (1 + n, 5)")
    sizes, mark = table[0, :3], table[0, 3]
    if mark != -1.0 or not np.array_equal(sizes, np.trunc(sizes)):
        raise ValueError("a voxel table's row 0 is (X, Y, Z, -1, default)")
    X, Y, Z = (int(n) for n in sizes)
    return X, Y, Z


def disjoint_blocks(
    blocks: np.ndarray, probabilities: np.ndarray, shape: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Disjoint blocks, in Morton order, from aligned cubes that may repeat or nest.

    Aligned cubes either nest or are disjoint. Where cubes nest, the smallest one's
    probability holds inside it (it is the more detailed knowledge) and the bigger
    one is split into octants around it, level by level (at most 7 new blocks per
    level per split); the same cube listed more than once keeps its highest
    probability (the cautious choice). Blocks that start outside the box cover no
    voxel of the map and are dropped.

    Parameters
    ----------
    blocks : ndarray of int64, shape (n, 4)
        Rows ``(x, y, z, log2_side)``, each corner a multiple of its side.
    probabilities : ndarray of float64, shape (n,)
    shape : tuple of int
        The box ``(X, Y, Z)``.

    Returns
    -------
    blocks, probabilities
        Arrays as :class:`VoxelMap` takes them.

    Raises
    ------
    ValueError
        If the arrays are not blocks (dtype, shape, alignment, range).
    """
    _check_blocks(blocks, probabilities, "disjoint_blocks")
    inside = (blocks[:, :3] < np.asarray(shape, dtype=np.int64)).all(axis=1)
    xyz, level, prob = blocks[inside, :3], blocks[inside, 3], probabilities[inside]
    codes = morton_codes(xyz)

    # The same cube twice: keep the last of each run sorted by p, the highest.
    order = np.lexsort((prob, level, codes))
    codes, level, xyz, prob = codes[order], level[order], np.take(xyz, order, axis=0), prob[order]
    last_of_run = np.ones(len(codes), dtype=bool)
    last_of_run[:-1] = (codes[1:] != codes[:-1]) | (level[1:] != level[:-1])
    codes, level, xyz, prob = (
        codes[last_of_run],
        level[last_of_run],
        xyz[last_of_run],
        prob[last_of_run],
    )

    top = int(level.max()) if len(level) else 0
    for log2_side in range(top, 0, -1):
        finer = level < log2_side
        if not finer.any():
            continue
        span_mask = ~np.int64((1 << (3 * log2_side)) - 1)
        covering = (level == log2_side) & np.isin(codes, codes[finer] & span_mask)
        if not covering.any():
            continue
        child_side = 1 << (log2_side - 1)
        child_codes = (codes[covering][:, None] + np.arange(8) * (child_side**3)).ravel()
        child_xyz = (xyz[covering][:, None, :] + OCTANT_OFFSETS * child_side).reshape(-1, 3)
        child_prob = np.repeat(prob[covering], 8)
        # An octant that is itself a block listed at that size keeps that block.
        listed = codes[level == log2_side - 1]
        new = ~np.isin(child_codes, listed) & (child_xyz < np.asarray(shape)).all(axis=1)
        keep = ~covering
        codes = np.concatenate((codes[keep], child_codes[new]))
        level = np.concatenate((level[keep], np.full(int(new.sum()), log2_side - 1)))
        xyz = np.concatenate((xyz[keep], child_xyz[new]))
        prob = np.concatenate((prob[keep], child_prob[new]))

    return _in_morton_order(xyz, level, prob, codes)


def _in_morton_order(
    xyz: np.ndarray, level: np.ndarray, prob: np.ndarray, codes: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Blocks ``(x, y, z, level)`` and their probabilities as new arrays, in Morton order."""
    order = np.argsort(morton_codes(xyz) if codes is None else codes, kind="stable")
    blocks = np.empty((len(order), 4), dtype=np.int64)
    blocks[:, :3] = np.take(xyz, order, axis=0)
    blocks[:, 3] = np.take(level, order)
    return blocks, np.take(prob, order).astype(np.float64)
