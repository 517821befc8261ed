"""The API's answers made from planner_core's objects: the one place they are converted.

The planner processes (:mod:`app.worker.jobs`) answer plans, streams and
abstractions with these, and the command line prints its plan with them, so
what is sent is always a model of :mod:`app.schemas`, the API's contract; a
path's blocks alone are written as JSON here, not made into models, since a
path on T_W has thousands (tests check them against the models).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.schemas import (
    Abstraction,
    AbstractionColumns,
    Block,
    Infeasible,
    Leaf,
    LeafBlocks,
    LeafColumns,
    NavPath,
    NavPathPlan,
    NavPathStreamRefinement,
    NewLeaves,
    NewVoxelLeaves,
    PathShape,
    Plan,
    RosPoint,
    RosPose,
    RosPoseStamped,
    StreamRefinement,
    Tree,
    TreeChanges,
    VoxelLeafBlocks,
    clean_cost,
    clean_metres,
)
from mapio import VoxelFrame, WorldFrame
from planner_core import BlockCosts, PlanningMap, Refinement
from planner_core.numbering import forest_blocks
from planner_core.paths import waypoint_indices
from planner_core.sparse import SparseCosts, SparseForest

__all__ = [
    "MAX_TREE_CHANGES",
    "abstraction",
    "abstraction_columns",
    "leaf_objects",
    "nav_path",
    "plan_json",
    "stream_refinement_json",
    "tree_changes",
]

MAX_TREE_CHANGES = 32768
"""Leaves (new and removed) a refinement's `tree_changes` carries at most: about 0.7 MB of
JSON, under an event's 1 MB. Past it the change is left out (`omitted`)."""


def _plan_fields(ref: Refinement, map_version: int) -> dict[str, Any]:
    """A Plan's fields but its path."""
    beta = None if ref.tree.kind == "T_W" else ref.tree.beta
    infeasible = ref.infeasibility
    return {
        "map_version": map_version,
        "beta": beta,
        "tree": Tree(kind=str(ref.tree.kind), beta=beta, rule=ref.tree.rule),
        "vertices": ref.vertices,
        "compression": ref.compression,
        "cost": ref.path.cost,
        "feasible": ref.path.feasible,
        "optimal": ref.optimal,
        "epsilon_obstacles": ref.epsilon_obstacles,
        "infeasible": None
        if infeasible is None
        else Infeasible(
            end=infeasible.end, reason=str(infeasible.reason), detail=infeasible.detail
        ),
    }


def _centres(blocks: np.ndarray, frame: WorldFrame | None) -> tuple[list, list]:
    """The blocks' ``x``, ``y`` as **Block** has them (:func:`app.schemas.clean_metres`), or
    None each where the map has no frame that converts points."""
    if frame is None or not frame.converts_points or not len(blocks):
        return [None] * len(blocks), [None] * len(blocks)
    xs, ys = frame.block_centres(blocks[:, 0], blocks[:, 1], blocks[:, 2])
    return [clean_metres(x) for x in xs.tolist()], [clean_metres(y) for y in ys.tolist()]


def _path_json(blocks: np.ndarray, frame: WorldFrame | None) -> bytes:
    """The JSON of a path's **Block** list, written here: a T_W path has thousands of
    blocks, and a model each cost 3 us (8 ms a 2,500-cell path, the first refinement a
    robot waits for after a patch); this takes a fifth of that, half with a world frame
    (its rounding of x, y). Tests check it against the models' JSON."""
    rows, cols, sizes = (blocks[:, k].tolist() for k in range(3))
    xs, ys = _centres(blocks, frame)
    if xs and xs[0] is None:
        block = '{"row":%d,"col":%d,"size":%d,"x":null,"y":null}'
        items = map(block.__mod__, zip(rows, cols, sizes, strict=True))
    else:
        block = '{"row":%d,"col":%d,"size":%d,"x":%r,"y":%r}'
        items = map(block.__mod__, zip(rows, cols, sizes, xs, ys, strict=True))
    return ("[" + ",".join(items) + "]").encode()


def _voxel_centres(blocks: np.ndarray, frame: VoxelFrame | None) -> list | None:
    """The blocks' centres ``[x, y, z]`` in metres as **VoxelBlock** has them, or None where
    the map has no frame."""
    if frame is None or not len(blocks):
        return None
    return [[clean_metres(v) for v in centre] for centre in frame.block_centres(blocks).tolist()]


def _voxel_path_json(blocks: np.ndarray, frame: VoxelFrame | None) -> bytes:
    """The JSON of a voxel map's path as a **VoxelBlock** list (written here, as
    :func:`_path_json`)."""
    corners = blocks.tolist()
    centres = _voxel_centres(blocks, frame)
    if centres is None:
        block = '{"voxel":[%d,%d,%d],"size":%d,"centre":null}'
        items = (block % tuple(b) for b in corners)
    else:
        block = '{"voxel":[%d,%d,%d],"size":%d,"centre":[%r,%r,%r]}'
        items = (block % (*b, *c) for b, c in zip(corners, centres, strict=True))
    return ("[" + ",".join(items) + "]").encode()


def _path_blocks(blocks: np.ndarray, frame: WorldFrame | None) -> list[Block]:
    xs, ys = _centres(blocks, frame)
    return [
        Block(row=r, col=c, size=s, x=x, y=y)
        for (r, c, s), x, y in zip(blocks.tolist(), xs, ys, strict=True)
    ]


def plan_json(
    ref: Refinement, frame: WorldFrame | None, map_version: int, shape: PathShape
) -> bytes:
    """The JSON of the **Plan** of a planner refinement on version ``map_version`` of a map
    with the world frame ``frame``, its path in ``shape``."""
    answer = Plan(**_plan_fields(ref, map_version), path=[])
    return _with_path(answer, ref.path.blocks, frame, shape)


def stream_refinement_json(
    ref: Refinement,
    frame: WorldFrame | None,
    map_version: int,
    seq: int,
    elapsed_ms: float,
    shape: PathShape,
    changes: TreeChanges | None = None,
    kept_from: int | None = None,
) -> bytes:
    """The data of a stream's ``event: refinement`` (a **StreamRefinement**, its path in
    ``shape``); ``kept_from``: the version whose optimum the refinement's path is (the
    planner's incumbent)."""
    event = StreamRefinement(
        **_plan_fields(ref, map_version),
        path=[],
        tree_changes=changes,
        seq=seq,
        elapsed_ms=elapsed_ms,
        kept_from=kept_from,
    )
    return _with_path(event, ref.path.blocks, frame, shape)


def _with_path(
    answer: Plan, blocks: np.ndarray, frame: WorldFrame | VoxelFrame | None, shape: PathShape
) -> bytes:
    """The JSON of ``answer`` (a **Plan** or a **StreamRefinement** with an empty path) with
    the path ``blocks`` in ``shape``: **Block** rows ``(row, col, size)``, or on a voxel map
    (a :class:`~mapio.VoxelFrame`, or rows ``(x, y, z, size)``) **VoxelBlock** ones.

    The waypoints are the path's ends and turns
    (:func:`planner_core.paths.waypoint_indices`): the same path, so the cost
    and the other fields stay as they are.
    """
    if shape.waypoints and len(blocks):
        blocks = blocks[waypoint_indices(blocks)]
    voxel_frame = frame if isinstance(frame, VoxelFrame) else None
    world_frame = frame if isinstance(frame, WorldFrame) else None
    voxels = blocks.shape[1] == 4
    if shape.format == "plan":
        # The key's one place: in a JSON string its quotes would be escaped.
        head = answer.model_dump_json().encode()
        if voxels:
            path_json = _voxel_path_json(blocks, voxel_frame)
        else:
            path_json = _path_json(blocks, world_frame)
        return head.replace(b'"path":[]', b'"path":' + path_json, 1)
    kind = NavPathStreamRefinement if isinstance(answer, StreamRefinement) else NavPathPlan
    if voxels:
        centres = _voxel_centres(blocks, voxel_frame) or []
        path = _nav_path([RosPoint(x=x, y=y, z=z) for x, y, z in centres])
    else:
        path = nav_path(_path_blocks(blocks, world_frame))
    nav = kind(**{**dict(answer), "path": path})
    return nav.model_dump_json().encode()


def nav_path(blocks: list[Block]) -> NavPath:
    """The ``nav_msgs/Path`` of a path's blocks: a pose at each block's ``x``, ``y``.

    Raises
    ------
    ValueError
        If a block has no position (its map has no world frame with yaw 0).
    """
    if any(block.x is None or block.y is None for block in blocks):
        raise ValueError("a nav_msgs/Path needs the blocks' x, y; the map has no world frame")
    return _nav_path([RosPoint(x=block.x, y=block.y) for block in blocks])


def _nav_path(positions: list[RosPoint]) -> NavPath:
    return NavPath(poses=[RosPoseStamped(pose=RosPose(position=p)) for p in positions])


def _blocks(pmap: PlanningMap | SparseForest, leaves: np.ndarray) -> dict[str, list[int]]:
    """Leaves' blocks as columns: ``row``, ``col``, ``size`` (``x``, ``y``, ``z``, ``size``
    on a voxel map)."""
    if isinstance(pmap, SparseForest):
        corners, sizes = forest_blocks(leaves, pmap.forest)
        return {**dict(zip("xyz", corners.T.tolist(), strict=True)), "size": sizes.tolist()}
    rows, cols, sizes = pmap.blocks(leaves)
    return {"row": rows.tolist(), "col": cols.tolist(), "size": sizes.tolist()}


def tree_changes(
    pmap: PlanningMap | SparseForest,
    costs: BlockCosts | SparseCosts,
    before: np.ndarray,
    after: np.ndarray,
) -> TreeChanges:
    """The leaves new in ``after`` and gone from ``before`` (leaf ids), on a grid or a voxel
    map; left out past :data:`MAX_TREE_CHANGES` leaves."""
    new = np.setdiff1d(after, before, assume_unique=True)
    removed = np.setdiff1d(before, after, assume_unique=True)
    voxels = isinstance(pmap, SparseForest)
    new_kind, removed_kind = (
        (NewVoxelLeaves, VoxelLeafBlocks) if voxels else (NewLeaves, LeafBlocks)
    )
    if new.size + removed.size > MAX_TREE_CHANGES:
        nothing = _blocks(pmap, np.empty(0, dtype=np.int64))
        return TreeChanges(
            complete=False,
            omitted=True,
            new=new_kind(**nothing, obstacle=[]),
            removed=removed_kind(**nothing),
        )
    return TreeChanges(
        complete=before.size == 0,
        omitted=False,
        new=new_kind(**_blocks(pmap, new), obstacle=costs.obstacle(new).tolist()),
        removed=removed_kind(**_blocks(pmap, removed)),
    )


def leaf_objects(pmap: PlanningMap, costs: BlockCosts, leaves: np.ndarray) -> list[Leaf]:
    """The leaves ``leaves`` (node ids) with their block costs, one **Leaf** each."""
    blocks = _blocks(pmap, leaves)
    values = [clean_cost(c) for c in costs.cost(leaves).tolist()]
    obstacles = costs.obstacle(leaves).tolist()
    return [
        Leaf(row=r, col=c, size=s, cost=v, obstacle=o)
        for r, c, s, v, o in zip(
            blocks["row"], blocks["col"], blocks["size"], values, obstacles, strict=True
        )
    ]


def abstraction(
    pmap: PlanningMap, beta: float | None, leaves: list[Leaf], vertices: int
) -> Abstraction:
    """T_beta (of ``vertices`` leaves in all) with the leaves ``leaves``."""
    return Abstraction(
        beta=beta, vertices=vertices, compression=vertices / pmap.real_cells, leaves=leaves
    )


def abstraction_columns(
    pmap: PlanningMap, costs: BlockCosts, beta: float | None, leaves: np.ndarray, vertices: int
) -> AbstractionColumns:
    """T_beta (of ``vertices`` leaves in all) with the leaves ``leaves`` (node ids) as columns."""
    columns = LeafColumns(
        **_blocks(pmap, leaves),
        cost=[clean_cost(c) for c in costs.cost(leaves).tolist()],
        obstacle=costs.obstacle(leaves).tolist(),
    )
    return AbstractionColumns(
        beta=beta, vertices=vertices, compression=vertices / pmap.real_cells, columns=columns
    )
