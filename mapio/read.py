"""One entry point: a map file's bytes in, a probabilistic occupancy grid out.

The format is detected from the content (magic bytes and headers), never from
a file name; each format has its module.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from mapio.errors import InvalidValueError, MapFileError
from mapio.frame import WorldFrame
from mapio.images import decode_image, image_kind, plain_image_occupancy
from mapio.movingai import read_movingai
from mapio.npy import NPY_MAGIC, read_npy
from mapio.occupancy_grid import read_occupancy_grid_json
from mapio.octomap import BT_MAGIC, OT_MAGIC
from mapio.parsers import checked_float
from mapio.ros import parse_ros_yaml, ros_occupancy

__all__ = [
    "DEFAULT_UNKNOWN",
    "SOURCE_FORMATS",
    "LoadedMap",
    "is_voxel_map",
    "read_map",
    "reader_input",
]

DEFAULT_UNKNOWN = 0.5
"""Occupancy probability given to a cell whose state the map does not know.

0.5 is the maximum-entropy belief about a cell nobody observed: it claims
neither free nor occupied. At the service's default epsilon of 0.5 such a cell
stays traversable but costs more than known free space, which is what nav2's
planners do with ``allow_unknown: true``.
"""

SOURCE_FORMATS = ("ros_map_server", "image", "occupancy_grid_json", "movingai", "npy")

_WHITESPACE = b" \t\n\r\v\f"
_ROS_YAML_IMAGE = re.compile(rb"^[ \t]*image[ \t]*:[ \t]*(\S[^\r\n]*)", re.MULTILINE)
_ROS_YAML_RESOLUTION = re.compile(rb"^[ \t]*resolution[ \t]*:", re.MULTILINE)


@dataclass(frozen=True)
class LoadedMap:
    """A map read from a file.

    Attributes
    ----------
    occupancy : ndarray of float64, shape (H, W)
        Probabilities of occupancy in ``[0, 1]``; row 0 is the TOP row of the
        picture (the map's highest y).
    frame : WorldFrame or None
        Resolution and origin, for formats that have them (ROS map_server,
        OccupancyGrid JSON).
    source_format : str
        One of :data:`SOURCE_FORMATS`.
    """

    occupancy: np.ndarray
    frame: WorldFrame | None
    source_format: str


def read_map(
    data: bytes,
    yaml_text: bytes | None = None,
    unknown: float = DEFAULT_UNKNOWN,
    max_cells: int | None = None,
) -> LoadedMap:
    """Read a map file's bytes into a probabilistic occupancy grid.

    Parameters
    ----------
    data : bytes
        The map file. With ``yaml_text`` it must be the PGM or PNG image that
        the YAML describes; without it, any supported format: a PGM or PNG
        image alone (p = 1 - shade, dark is occupied), a
        ``nav_msgs/OccupancyGrid`` as JSON, a Moving AI ``.map`` or a ``.npy``.
    yaml_text : bytes, optional
        The ROS map_server YAML (:mod:`mapio.ros` has nav2's rules).
    unknown : float
        Occupancy probability stored for cells the file marks unknown
        (ROS value -1, non-opaque pixels where nav2 says so).
    max_cells : int, optional
        If given, files whose header announces more than this many cells raise
        :class:`MapTooLargeError` before their pixels are decoded.

    Returns
    -------
    LoadedMap

    Raises
    ------
    MapFileError
        For every file that cannot be read; ``field`` says which part.
    MapTooLargeError
        For a file over ``max_cells``.
    InvalidValueError
        If ``unknown`` is not in ``[0, 1]`` (field ``unknown``).
    ValueError
        If ``max_cells`` is not positive.
    """
    unknown = checked_float(unknown, "unknown", minimum=0.0, maximum=1.0)
    try:
        return _read(data, yaml_text, unknown, max_cells)
    except MapFileError:
        raise
    except InvalidValueError as exc:  # a number the readers' parsers refused
        raise MapFileError(exc.reason, exc.field) from None


def reader_input(data: object, **limits: int | None) -> bytes:
    """A reader's file as bytes, its size limits checked (each a positive integer or None).

    Raises
    ------
    ValueError
        If a limit is not a positive integer or None.
    TypeError
        If ``data`` is not bytes-like.
    """
    for name, limit in limits.items():
        if limit is not None and (
            isinstance(limit, bool) or not isinstance(limit, int) or limit < 1
        ):
            raise ValueError(f"{name} must be a positive integer or None, got {limit!r}")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"data must be bytes, got {type(data).__name__}")
    return bytes(data)


def _read(data: bytes, yaml_text: bytes | None, unknown: float, max_cells: int | None) -> LoadedMap:
    data = reader_input(data, max_cells=max_cells)

    kind = image_kind(data)
    if yaml_text is not None:
        params = parse_ros_yaml(bytes(yaml_text))
        if kind is None:
            raise MapFileError(
                "a ROS map_server YAML was given, so the map file must be its PGM or PNG "
                f"image, but the file {_describe_start(data)}"
            )
        image = decode_image(data, kind, max_cells)
        occupancy = ros_occupancy(image, params, unknown)
        height, width = occupancy.shape
        frame = WorldFrame(params.resolution, params.origin, height, width)
        return LoadedMap(occupancy, frame, "ros_map_server")

    if kind is not None:
        image = decode_image(data, kind, max_cells)
        return LoadedMap(plain_image_occupancy(image, unknown), None, "image")
    if data.startswith(NPY_MAGIC):
        return LoadedMap(read_npy(data, max_cells), None, "npy")
    head = data[:4096].lstrip(b"\xef\xbb\xbf" + _WHITESPACE)[:16]
    if head.startswith(b"{"):
        occupancy, frame = read_occupancy_grid_json(data, unknown, max_cells)
        return LoadedMap(occupancy, frame, "occupancy_grid_json")
    if re.match(rb"type[ \t]", head):
        return LoadedMap(read_movingai(data, max_cells), None, "movingai")
    if is_voxel_map(data):
        raise MapFileError(
            "the file is a 3-D voxel map (a Moving AI .3dmap or an OctoMap .ot or .bt), not a "
            "2-D grid: mapio.read_voxel_map reads it"
        )
    if not data:
        raise MapFileError("unrecognised map format: the file is empty")
    if not data.strip():
        raise MapFileError("unrecognised map format: the file holds only whitespace")
    named = _ROS_YAML_IMAGE.search(data[:65536])
    if named is not None and _ROS_YAML_RESOLUTION.search(data[:65536]):
        image_name = named[1].decode("utf-8", "replace").strip().strip("'\"")[:80]
        raise MapFileError(
            "the file is a ROS map_server YAML (it has 'image:' and 'resolution:' keys), not a "
            f"map: send it as the YAML and the image it names ({image_name!r}) as the map file"
        )
    raise MapFileError(
        f"unrecognised map format: the file {_describe_start(data)}; expected a PGM or PNG "
        "image (with or without its ROS YAML), OccupancyGrid JSON, a Moving AI .map or a "
        ".npy array"
    )


def _describe_start(data: bytes) -> str:
    if not data:
        return "is empty"
    return f"starts with {data[:16]!r} ({len(data)} bytes)"


_MOVINGAI3D_HEADER = re.compile(rb"voxel[ \t]")
_LEADING = b"\xef\xbb\xbf \t\n\r\v\f"


def is_voxel_map(data: bytes) -> bool:
    """Whether the bytes are a 3-D voxel map (:func:`mapio.read_voxel_map` reads them),
    from their first bytes.

    True for a Moving AI ``.3dmap`` (first line ``voxel ...``, after an optional BOM
    and blank lines) and an OctoMap ``.ot`` or ``.bt`` (their magic first line). It
    says which reader to try, not that the file is valid.
    """
    if data.startswith((OT_MAGIC, BT_MAGIC)):
        return True
    return _MOVINGAI3D_HEADER.match(data[:4096].lstrip(_LEADING)) is not None
