"""Map files in, the world frame out: the formats robotics people already have.

Not the paper's method (that is :mod:`planner_core`): this package reads map
files into probabilistic occupancy grids (2-D, dense) and voxel maps (3-D, held
as blocks), one module per format, and maps points between cells and metres.

- :mod:`mapio.read`: :func:`read_map`, which detects the format from the content;
- :mod:`mapio.read3d`: :func:`read_voxel_map` and :func:`is_voxel_map`, the same for 3-D;
- :mod:`mapio.ros`: ROS map_server YAML and nav2's pixel rules;
- :mod:`mapio.images`: PGM and PNG decoding;
- :mod:`mapio.occupancy_grid`: ``nav_msgs/OccupancyGrid`` as JSON;
- :mod:`mapio.movingai`: Moving AI ``.map`` grids;
- :mod:`mapio.npy`: NumPy ``.npy`` arrays, read without pickle (:func:`load_npy` reads a
  patch body too);
- :mod:`mapio.movingai3d`: Moving AI ``.3dmap`` voxel maps;
- :mod:`mapio.octomap`: OctoMap ``.ot`` and ``.bt`` octrees;
- :mod:`mapio.voxels`: :class:`VoxelMap`, a voxel map held sparsely, and :class:`VoxelFrame`;
- :mod:`mapio.frame`: :class:`WorldFrame`, metres to cells and back;
- :mod:`mapio.parsers`: the number parsers every reader and request parameter uses;
- :mod:`mapio.errors`: the errors, each naming its field.
"""

from mapio.errors import (
    InvalidValueError,
    MapFileError,
    MapTooLargeError,
    VoxelMapTooLargeError,
    excerpt,
)
from mapio.frame import WorldFrame
from mapio.npy import NPY_MAGIC, load_npy
from mapio.parsers import (
    NATURAL_PATTERN,
    NUMBER_PATTERN,
    checked_float,
    checked_int,
    list_pattern,
    parse_float,
    parse_int,
)
from mapio.read import DEFAULT_UNKNOWN, SOURCE_FORMATS, LoadedMap, read_map
from mapio.read3d import DEFAULT_MAX_BLOCKS, DEFAULT_MAX_VOXELS, is_voxel_map, read_voxel_map
from mapio.voxels import VOXEL_FORMATS, VoxelFrame, VoxelMap

__all__ = [
    "DEFAULT_MAX_BLOCKS",
    "DEFAULT_MAX_VOXELS",
    "DEFAULT_UNKNOWN",
    "NATURAL_PATTERN",
    "NPY_MAGIC",
    "NUMBER_PATTERN",
    "SOURCE_FORMATS",
    "VOXEL_FORMATS",
    "InvalidValueError",
    "LoadedMap",
    "MapFileError",
    "MapTooLargeError",
    "VoxelFrame",
    "VoxelMap",
    "VoxelMapTooLargeError",
    "WorldFrame",
    "checked_float",
    "checked_int",
    "excerpt",
    "is_voxel_map",
    "list_pattern",
    "load_npy",
    "parse_float",
    "parse_int",
    "read_map",
    "read_voxel_map",
]
