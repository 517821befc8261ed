"""The API's answers made from planner_core's objects: the one place they are converted.

The planner processes (:mod:`app.worker.jobs`) answer plans, streams and
abstractions with these, and the command line prints its plan with them, so
what is sent is always a model of :mod:`app.schemas`, the API's contract.
"""

from __future__ import annotations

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
    PathShape,
    Plan,
    RosPoint,
    RosPose,
    RosPoseStamped,
    StreamRefinement,
    Tree,
    TreeChanges,
    clean_cost,
)
from mapio import WorldFrame
from planner_core import BlockCosts, PlanningMap, Refinement
from planner_core.paths import waypoint_indices

__all__ = [
    "MAX_TREE_CHANGES",
    "abstraction",
    "abstraction_columns",
    "leaf_objects",
    "nav_path",
    "plan",
    "shaped",
    "stream_refinement",
    "tree_changes",
]

MAX_TREE_CHANGES = 32768
"""Leaves (new and removed) a refinement's `tree_changes` carries at most: about 0.7 MB of
JSON, under an event's 1 MB. Past it the change is left out (`omitted`)."""


def plan(ref: Refinement, frame: WorldFrame | None = None, map_version: int = 1) -> Plan:
    """The Plan of a planner refinement on version ``map_version`` of a map with the world
    frame ``frame``."""
    blocks = ref.path.blocks
    if frame is not None and frame.converts_points and len(blocks):
        xs, ys = frame.block_centres(blocks[:, 0], blocks[:, 1], blocks[:, 2])
        centres = zip(xs.tolist(), ys.tolist(), strict=True)
    else:
        centres = ((None, None) for _ in range(len(blocks)))
    beta = None if ref.tree.kind == "T_W" else ref.tree.beta
    infeasible = ref.infeasibility
    return Plan(
        map_version=map_version,
        beta=beta,
        tree=Tree(kind=str(ref.tree.kind), beta=beta, rule=ref.tree.rule),
        vertices=ref.vertices,
        compression=ref.compression,
        cost=ref.path.cost,
        feasible=ref.path.feasible,
        optimal=ref.optimal,
        epsilon_obstacles=ref.epsilon_obstacles,
        infeasible=None
        if infeasible is None
        else Infeasible(
            end=infeasible.end, reason=str(infeasible.reason), detail=infeasible.detail
        ),
        path=[
            Block(row=r, col=c, size=s, x=x, y=y)
            for (r, c, s), (x, y) in zip(blocks.tolist(), centres, strict=True)
        ],
    )


def stream_refinement(
    ref: Refinement,
    frame: WorldFrame | None,
    map_version: int,
    seq: int,
    elapsed_ms: float,
    changes: TreeChanges | None = None,
) -> StreamRefinement:
    """The data of a stream's ``event: refinement``."""
    return StreamRefinement(
        **dict(plan(ref, frame, map_version)), tree_changes=changes, seq=seq, elapsed_ms=elapsed_ms
    )


def nav_path(blocks: list[Block]) -> NavPath:
    """The ``nav_msgs/Path`` of a path's blocks: a pose at each block's ``x``, ``y``.

    Raises
    ------
    ValueError
        If a block has no position (its map has no world frame with yaw 0).
    """
    if any(block.x is None or block.y is None for block in blocks):
        raise ValueError("a nav_msgs/Path needs the blocks' x, y; the map has no world frame")
    return NavPath(
        poses=[
            RosPoseStamped(pose=RosPose(position=RosPoint(x=block.x, y=block.y)))
            for block in blocks
        ]
    )


def shaped(answer: Plan, shape: PathShape) -> Plan:
    """``answer`` (a **Plan** or a **StreamRefinement**) with its path in ``shape``.

    The waypoints are the path's ends and turns
    (:func:`planner_core.paths.waypoint_indices`): the same path, so the
    cost and the other fields stay as they are.
    """
    path = answer.path
    if shape.waypoints and path:
        blocks = np.array([(block.row, block.col, block.size) for block in path])
        path = [path[i] for i in waypoint_indices(blocks).tolist()]
    if shape.format == "plan":
        return answer.model_copy(update={"path": path})
    kind = NavPathStreamRefinement if isinstance(answer, StreamRefinement) else NavPathPlan
    return kind(**{**dict(answer), "path": nav_path(path)})


def _blocks(pmap: PlanningMap, leaves: np.ndarray) -> dict[str, list[int]]:
    rows, cols, sizes = pmap.blocks(leaves)
    return {"row": rows.tolist(), "col": cols.tolist(), "size": sizes.tolist()}


def tree_changes(
    pmap: PlanningMap, costs: BlockCosts, before: np.ndarray, after: np.ndarray
) -> TreeChanges:
    """The leaves new in ``after`` and gone from ``before`` (leaf ids); left out past
    :data:`MAX_TREE_CHANGES` leaves."""
    new = np.setdiff1d(after, before, assume_unique=True)
    removed = np.setdiff1d(before, after, assume_unique=True)
    if new.size + removed.size > MAX_TREE_CHANGES:
        nothing = {"row": [], "col": [], "size": []}
        return TreeChanges(
            complete=False,
            omitted=True,
            new=NewLeaves(**nothing, obstacle=[]),
            removed=LeafBlocks(**nothing),
        )
    return TreeChanges(
        complete=before.size == 0,
        omitted=False,
        new=NewLeaves(**_blocks(pmap, new), obstacle=costs.obstacle(new).tolist()),
        removed=LeafBlocks(**_blocks(pmap, removed)),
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
