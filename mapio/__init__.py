"""Map files in, the world frame out: the formats robotics people already have.

Not the paper's method (that is :mod:`planner_core`): this package reads map
files into probabilistic occupancy grids, one module per format, and maps
points between cells and metres.

- :mod:`mapio.read`: :func:`read_map`, which detects the format from the content;
- :mod:`mapio.ros`: ROS map_server YAML and nav2's pixel rules;
- :mod:`mapio.images`: PGM and PNG decoding;
- :mod:`mapio.occupancy_grid`: ``nav_msgs/OccupancyGrid`` as JSON;
- :mod:`mapio.movingai`: Moving AI ``.map`` grids;
- :mod:`mapio.npy`: NumPy ``.npy`` arrays, read without pickle (:func:`load_npy` reads a
  patch body too);
- :mod:`mapio.frame`: :class:`WorldFrame`, metres to cells and back;
- :mod:`mapio.parsers`: the number parsers every reader and request parameter uses;
- :mod:`mapio.errors`: the errors, each naming its field.
"""

from mapio.errors import InvalidValueError, MapFileError, MapTooLargeError, excerpt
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

__all__ = [
    "DEFAULT_UNKNOWN",
    "NATURAL_PATTERN",
    "NPY_MAGIC",
    "NUMBER_PATTERN",
    "SOURCE_FORMATS",
    "InvalidValueError",
    "LoadedMap",
    "MapFileError",
    "MapTooLargeError",
    "WorldFrame",
    "checked_float",
    "checked_int",
    "excerpt",
    "list_pattern",
    "load_npy",
    "parse_float",
    "parse_int",
    "read_map",
]
