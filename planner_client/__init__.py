"""A Python client of the qtree-planner service.

It needs httpx, httpx-sse and numpy only, none of the service's packages.
:class:`Client` blocks, :class:`AsyncClient` is its asyncio twin; both
upload maps (a file's path or bytes, or a numpy grid; 3-D voxel maps too), plan
once, and stream refinements that resume by themselves when the connection drops.
Answers are dataclasses mirroring the API's schemas
(:mod:`planner_client.models`); every problem the service answers is an
:class:`ApiError` with its status, field and detail.

Examples
--------
``base_url`` is where the service answers, e.g. ``"http://127.0.0.1:8000"`` (the
examples run as tests against a real service, ``...`` standing for any text).

>>> from planner_client import ApiError, Client, Refinement
>>> with Client(base_url) as client:
...     for event in client.stream("demo", (4, 4), (123, 123)):
...         if isinstance(event, Refinement):
...             print(f"{event.seq}: cost {event.cost:.3f}, {event.vertices} vertices")
...         else:
...             print("done:", event.reason)
1: cost ...
done: optimal

A goal inside an obstacle has no feasible path: the plan says so (and why), and its
path is the one through the fewest obstacle cells.

>>> with Client(base_url) as client:
...     plan = client.plan("demo", (4, 4), (60, 70))
>>> plan.feasible, plan.infeasible.end, plan.infeasible.reason
(False, 'goal', 'goal_occupied')
>>> with Client(base_url) as client:
...     client.plan("demo", (4, 4), (500, 5))
Traceback (most recent call last):
...
planner_client.errors.ApiError: goal: goal (500, 5) is outside the map of 128 x 128 cells
"""

from planner_client.aio import AsyncClient
from planner_client.client import Client
from planner_client.errors import ApiError
from planner_client.models import (
    XY,
    Block,
    Cell,
    Done,
    Header,
    Infeasible,
    MapChanged,
    MapInfo,
    MapPatched,
    NavPath,
    Orientation,
    Plan,
    Point,
    Pose,
    PoseStamped,
    Position,
    Refinement,
    Settled,
    Tree,
    Voxel,
    VoxelBlock,
)

__all__ = [
    "XY",
    "ApiError",
    "AsyncClient",
    "Block",
    "Cell",
    "Client",
    "Done",
    "Header",
    "Infeasible",
    "MapChanged",
    "MapInfo",
    "MapPatched",
    "NavPath",
    "Orientation",
    "Plan",
    "Point",
    "Pose",
    "PoseStamped",
    "Position",
    "Refinement",
    "Settled",
    "Tree",
    "Voxel",
    "VoxelBlock",
]
