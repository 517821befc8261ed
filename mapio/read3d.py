"""One entry point for 3-D voxel maps: a file's bytes in, a sparse :class:`VoxelMap` out.

The format is detected from the content, never from a file name:
:func:`is_voxel_map` tells a voxel map from the 2-D formats of :func:`mapio.read_map`,
so an upload can be routed before either reader runs.

Two limits, because a voxel map's box and its content are of unrelated sizes:
``max_voxels`` bounds the box (``X * Y * Z``) and ``max_blocks`` the content (the
lines of a ``.3dmap``, the leaves of an OctoMap tree). No reader allocates anything
of the box's size, so memory follows the content, which ``max_blocks`` bounds
(about 40 bytes a block once read); ``max_voxels`` only keeps out boxes no caller
means to plan on, and can be generous. The defaults admit Moving AI's A1.3dmap
(89 M voxels in its box, 123 k blocked) many times over, and refuse
``voxel 100000 100000 100000`` (10**15 voxels) from its first line.
"""

from __future__ import annotations

from mapio.errors import InvalidValueError, MapFileError
from mapio.movingai3d import read_movingai3d
from mapio.octomap import BT_MAGIC, OT_MAGIC, read_octomap
from mapio.parsers import checked_float
from mapio.read import DEFAULT_UNKNOWN, is_voxel_map, reader_input
from mapio.voxels import VoxelMap

__all__ = ["DEFAULT_MAX_BLOCKS", "DEFAULT_MAX_VOXELS", "is_voxel_map", "read_voxel_map"]

DEFAULT_MAX_VOXELS = 2**36
"""A generous box limit: 4096 x 4096 x 4096 voxels (68.7 G), 771 times A1.3dmap's box."""

DEFAULT_MAX_BLOCKS = 2**22
"""The content limit: 4,194,304 blocks (about 170 MB once read), as many as the cells of
the largest 2-D grid the service takes by default (2048 x 2048); 34 times A1.3dmap's."""


def read_voxel_map(
    data: bytes,
    *,
    max_voxels: int | None,
    max_blocks: int | None,
    unknown: float = DEFAULT_UNKNOWN,
) -> VoxelMap:
    """Read a voxel map file's bytes into a sparse :class:`VoxelMap`.

    Parameters
    ----------
    data : bytes
        A Moving AI ``.3dmap`` or an OctoMap ``.ot`` (``OcTree``, ``ColorOcTree``)
        or ``.bt`` file.
    max_voxels : int or None
        The most voxels the box may have (``None``: any box up to
        :data:`~mapio.voxels.MAX_AXIS_VOXELS` a side); :data:`DEFAULT_MAX_VOXELS`
        is a generous choice.
    max_blocks : int or None
        The most blocks the content may make (``.3dmap``: lines after the header;
        OctoMap: leaves); this is the limit that bounds memory.
        :data:`DEFAULT_MAX_BLOCKS` is the suggested choice.
    unknown : float
        p(occupied) of the space an OctoMap tree never observed (the map's
        ``default``); a ``.3dmap``'s unlisted voxels are free, whatever this is.

    Returns
    -------
    VoxelMap

    Raises
    ------
    MapFileError
        For every file that cannot be read, ``field`` ``"file"``, the reason naming
        the line or byte offset at fault.
    VoxelMapTooLargeError
        For a file over ``max_voxels`` or ``max_blocks``, refused before anything
        of that size is built.
    InvalidValueError
        If ``unknown`` is not in ``[0, 1]`` (field ``unknown``).
    ValueError
        If a limit is not a positive integer or None.
    """
    unknown = checked_float(unknown, "unknown", minimum=0.0, maximum=1.0)
    data = reader_input(data, max_voxels=max_voxels, max_blocks=max_blocks)
    try:
        if data.startswith((OT_MAGIC, BT_MAGIC)):
            return read_octomap(data, max_voxels, max_blocks, unknown)
        if is_voxel_map(data):
            return read_movingai3d(data, max_voxels, max_blocks)
    except MapFileError:
        raise
    except InvalidValueError as exc:  # a number the readers' parsers refused
        raise MapFileError(exc.reason, exc.field) from None
    start = f"starts with {data[:16]!r} ({len(data)} bytes)" if data else "is empty"
    raise MapFileError(
        f"unrecognised voxel map format: the file {start}; expected a Moving AI .3dmap "
        "('voxel X Y Z' first) or an OctoMap .ot or .bt ('# Octomap OcTree file' or "
        "'# Octomap OcTree binary file' first)"
    )
