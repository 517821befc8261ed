"""Map files in, the world frame out: the formats robotics people already have.

Not the paper's method (that is :mod:`planner_core`): this package reads ROS
map_server maps, images, ``nav_msgs/OccupancyGrid`` JSON, Moving AI ``.map``
files and NumPy ``.npy`` arrays into probabilistic occupancy grids, and maps
points between cells and metres.
"""

from mapio.files import (
    DEFAULT_UNKNOWN,
    LoadedMap,
    MapFileError,
    MapTooLargeError,
    block_centers,
    cell_center,
    read_map,
    world_to_cell,
)

__all__ = [
    "DEFAULT_UNKNOWN",
    "LoadedMap",
    "MapFileError",
    "MapTooLargeError",
    "block_centers",
    "cell_center",
    "read_map",
    "world_to_cell",
]
