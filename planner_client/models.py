"""The API's bodies as dataclasses: maps, plans, stream events, and the points a request takes.

Each class mirrors the schema of the same name in the service's OpenAPI
document (``GET /openapi.json``), field for field and in the same order, so
``dataclasses.asdict`` gives the JSON the service sent. ``from_json`` reads
the fields it knows and ignores any the service adds later.

On a 3-D voxel map (a Moving AI ``.3dmap``, an OctoMap ``.ot`` or ``.bt``) a point is
a voxel ``(x, y, z)`` (:class:`Voxel`) or metres with a ``z`` (``XY(x, y, z)``), the
map's :class:`MapInfo` has a ``depth``, and a path is a list of :class:`VoxelBlock`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal, NamedTuple

__all__ = [
    "XY",
    "Block",
    "Cell",
    "Done",
    "Header",
    "MapInfo",
    "NavPath",
    "Orientation",
    "Plan",
    "Point",
    "Pose",
    "PoseStamped",
    "Position",
    "Refinement",
    "Tree",
    "Voxel",
    "VoxelBlock",
]


class Cell(NamedTuple):
    """A cell of the stored grid, ``(row, col)``, row 0 at the top."""

    row: int
    col: int


class Voxel(NamedTuple):
    """A voxel of a 3-D voxel map, ``(x, y, z)``, in the order of the map file's axes."""

    x: int
    y: int
    z: int


@dataclass(frozen=True)
class XY:
    """A point in metres in the map frame (maps with a world frame only): ``x``, ``y``,
    and on a voxel map ``z`` too (None on a 2-D map)."""

    x: float
    y: float
    z: float | None = None


Point = Cell | Voxel | XY | tuple[int, int] | tuple[int, int, int] | list[int] | Mapping[str, float]
"""A start or goal: ``(row, col)`` (a :class:`Cell`, a tuple or a list) or, on a voxel map,
``(x, y, z)`` (a :class:`Voxel`, a tuple or a list); or metres as an :class:`XY` or
``{"x": .., "y": ..}``, with a ``z`` on a voxel map."""


def _fields(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    """The values of ``cls``'s fields in ``data`` (other keys are ignored; a field with a
    default may be missing, as from a service older than it)."""
    return {
        field.name: data[field.name]
        for field in dataclasses.fields(cls)
        if field.name in data or field.default is dataclasses.MISSING
    }


@dataclass(frozen=True)
class Block:
    """A quadtree block on a path: top-left cell, side, and its centre in metres (or None)."""

    row: int
    col: int
    size: int
    x: float | None
    y: float | None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Block:
        return cls(**_fields(cls, data))


@dataclass(frozen=True)
class VoxelBlock:
    """An octree block on a path on a voxel map: its lowest voxel, its side in voxels, and
    the centre ``(x, y, z)`` in metres of its part inside the map (None without a frame)."""

    voxel: Voxel
    size: int
    centre: tuple[float, float, float] | None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> VoxelBlock:
        centre = data["centre"]
        return cls(
            voxel=Voxel(*data["voxel"]),
            size=data["size"],
            centre=None if centre is None else tuple(centre),
        )


@dataclass(frozen=True)
class Header:
    """``std_msgs/Header`` without a stamp."""

    frame_id: str


@dataclass(frozen=True)
class Position:
    """``geometry_msgs/Point``, metres."""

    x: float
    y: float
    z: float


@dataclass(frozen=True)
class Orientation:
    """``geometry_msgs/Quaternion``."""

    x: float
    y: float
    z: float
    w: float


@dataclass(frozen=True)
class Pose:
    """``geometry_msgs/Pose``."""

    position: Position
    orientation: Orientation


@dataclass(frozen=True)
class PoseStamped:
    """``geometry_msgs/PoseStamped``."""

    header: Header
    pose: Pose

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PoseStamped:
        pose = data["pose"]
        return cls(
            header=Header(**_fields(Header, data["header"])),
            pose=Pose(
                position=Position(**_fields(Position, pose["position"])),
                orientation=Orientation(**_fields(Orientation, pose["orientation"])),
            ),
        )


@dataclass(frozen=True)
class NavPath:
    """``nav_msgs/Path``: a pose per path block (``format="nav_path"``)."""

    header: Header
    poses: list[PoseStamped]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> NavPath:
        return cls(
            header=Header(**_fields(Header, data["header"])),
            poses=[PoseStamped.from_json(pose) for pose in data["poses"]],
        )


def _path(data: Any) -> list[Block] | list[VoxelBlock] | NavPath:
    if isinstance(data, Mapping):
        return NavPath.from_json(data)
    return [
        VoxelBlock.from_json(block) if "voxel" in block else Block.from_json(block)
        for block in data
    ]


@dataclass(frozen=True)
class Tree:
    """What a plan's tree is: ``T_beta`` of the schedule, a ``refined`` one (by ``rule``), or
    the finest, ``T_W``."""

    kind: Literal["T_beta", "refined", "T_W"]
    beta: float | None
    rule: str | None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Tree:
        return cls(**_fields(cls, data))


@dataclass(frozen=True)
class Infeasible:
    """Why a problem has no epsilon-feasible path: ``end`` (``"start"`` or ``"goal"``), the
    ``reason`` (``start_occupied``, ``goal_occupied`` or ``goal_unreachable``) and a
    ``detail`` for people."""

    end: Literal["start", "goal"]
    reason: Literal["start_occupied", "goal_occupied", "goal_unreachable"]
    detail: str

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Infeasible:
        return cls(**_fields(cls, data))


@dataclass(frozen=True)
class Plan:
    """An optimal path on one tree of the map (``POST /maps/{id}/plan``).

    ``path`` is a list of :class:`Block` (of :class:`VoxelBlock` on a voxel map),
    or a :class:`NavPath` when asked for with ``format="nav_path"``. When no
    epsilon-feasible path exists, ``infeasible`` says which end rules it out and
    why, and the path is the least-obstacle optimum (``feasible`` is False); this
    client marks such a plan rather than raising, so the path is still there to use
    or draw.
    """

    map_version: int
    """The version of the map the path was planned on (1 as uploaded)."""
    beta: float | None
    tree: Tree
    vertices: int
    compression: float
    cost: float
    feasible: bool
    optimal: bool
    epsilon_obstacles: int
    infeasible: Infeasible | None
    path: list[Block] | list[VoxelBlock] | NavPath

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Plan:
        return cls(**_plan_fields(cls, data))


def _plan_fields(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    # A service from before `infeasible` and versions existed does not send them.
    infeasible = data.get("infeasible")
    return {
        **_fields(cls, {"map_version": 1, **data, "infeasible": None}),
        "tree": Tree.from_json(data["tree"]),
        "infeasible": None if infeasible is None else Infeasible.from_json(infeasible),
        "path": _path(data["path"]),
    }


@dataclass(frozen=True)
class Refinement(Plan):
    """An ``event: refinement`` of a plan stream: a :class:`Plan`, its number and its time.

    ``tree_changes`` is the JSON the service sends when a stream asks for it (the
    viewer does); this client's streams do not, so it is None. ``kept_from``: on a
    follow-mode stream's new version, the first refinement's path is its optimum on that
    earlier version, at its cost on this one (not known to be optimal: the optimum
    follows); else None.
    """

    tree_changes: Mapping[str, Any] | None
    seq: int
    elapsed_ms: float
    kept_from: int | None = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Refinement:
        return cls(**_plan_fields(cls, data))


@dataclass(frozen=True)
class Done:
    """The ``event: done`` that ends a plan stream: at the optimum (``optimal``), after the
    one least-obstacle path of a problem with no feasible path (``infeasible``; the last
    refinement's ``infeasible`` says why), at the deadline (``deadline``), or when the job
    used the planner time the service allows (``time_limit``).

    (A ``done`` with reason ``shutdown``, from a service that is stopping, is
    not handed on: the client resumes the stream.)
    """

    reason: Literal["optimal", "infeasible", "deadline", "time_limit"]
    refinements: int
    """The ``seq`` of the last refinement on ``map_version``."""
    elapsed_ms: float
    map_version: int = 1

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Done:
        # A service from before versions existed does not send map_version.
        return cls(**_fields(cls, {"map_version": 1, **data}))


@dataclass(frozen=True)
class Settled:
    """A follow-mode stream's ``event: settled``: the planner is done with ``map_version``
    (``optimal``, or ``infeasible``), and the stream waits for the map's next version.
    ``kept_from``: the optimum it settled on at that earlier version is still the optimum
    (same path, same cost; no refinement was sent), or None."""

    reason: Literal["optimal", "infeasible"]
    map_version: int
    refinements: int
    elapsed_ms: float
    kept_from: int | None = None

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Settled:
        return cls(**_fields(cls, data))


@dataclass(frozen=True)
class MapChanged:
    """A stream's ``event: map``: the map has a new ``version``, the refinements that follow
    are planned on it, and ``region`` ``(top, left, height, width)`` holds the cells changed
    since ``previous_version``. Costs may rise across it (Theorem 1 holds within a version)."""

    version: int
    previous_version: int
    region: tuple[int, int, int, int]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MapChanged:
        return cls(
            version=data["version"],
            previous_version=data["previous_version"],
            region=_region(data["region"]),
        )


@dataclass(frozen=True)
class MapInfo:
    """A stored map (``GET /maps/{id}``).

    On a 3-D voxel map ``height``, ``width`` and ``depth`` are its voxels along x, y and
    z, ``tiles`` has three numbers (octree tiles along x, y, z) and ``origin`` is
    ``(x, y, z)`` of voxel (0, 0, 0)'s lowest corner; on a 2-D grid ``depth`` is None,
    ``tiles`` is ``(rows, cols)`` and ``origin`` is ROS map_server's ``(x, y, yaw)``.
    """

    id: str
    version: int
    name: str | None
    height: int
    width: int
    depth: int | None = dataclasses.field(default=None, kw_only=True)
    levels: int
    tiles: tuple[int, ...]
    resolution: float | None
    origin: tuple[float, float, float] | None
    source_format: str
    created_at: datetime
    prepared: bool

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MapInfo:
        origin = data["origin"]
        return cls(
            **{
                **_fields(cls, {"version": 1, **data}),
                "tiles": tuple(data["tiles"]),
                "origin": None if origin is None else tuple(origin),
                "created_at": datetime.fromisoformat(data["created_at"]),
            }
        )


@dataclass(frozen=True)
class MapPatched:
    """A patch's answer (``PATCH /maps/{id}``): the map's new version and the cells changed,
    ``(top, left, height, width)`` in the service's rows (row 0 at the top)."""

    id: str
    version: int
    region: tuple[int, int, int, int]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MapPatched:
        return cls(id=data["id"], version=data["version"], region=_region(data["region"]))


def _region(data: Mapping[str, Any]) -> tuple[int, int, int, int]:
    """A rectangle of the API (``top``, ``left``, ``height``, ``width``) as a tuple."""
    return (data["top"], data["left"], data["height"], data["width"])
