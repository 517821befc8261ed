"""The answers' JSON against the API's models: a path's blocks, written as JSON by
``app.answers`` rather than made into models, are the blocks a **Block** list of the
planner's path serialises to, with and without a world frame, in every path shape."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import cells, grids

from app import answers
from app.schemas import (
    Block,
    NavPathStreamRefinement,
    PathShape,
    Plan,
    StreamRefinement,
    VoxelBlock,
)
from mapio import VoxelFrame, WorldFrame
from planner_core import AnytimePlanner, CostParameters, PlanningProblem, prepare_map
from planner_core.anytime import VolumePlanner, volume_tree_refinement
from planner_core.paths import waypoint_indices
from planner_core.sparse import prepare_sparse, sparse_costs

FRAMES = [
    None,
    WorldFrame(resolution=0.05, origin=(-10.0, -7.3, 0.0), height=0, width=0),
    WorldFrame(resolution=0.1, origin=(3.0, 2.0, 0.7), height=0, width=0),  # yaw: no x, y
    WorldFrame(resolution=0.013, origin=(-0.00001, 1e-7, 0.0), height=0, width=0),
]


def _framed(frame: WorldFrame | None, occupancy: np.ndarray) -> WorldFrame | None:
    if frame is None:
        return None
    height, width = occupancy.shape
    return WorldFrame(frame.resolution, frame.origin, height, width)


def _blocks(blocks: np.ndarray, frame: WorldFrame | None) -> list[dict]:
    """The blocks as models, then as JSON: x, y from the frame's centres, through the model's
    own rounding."""
    if frame is not None and frame.converts_points:
        xs, ys = frame.block_centres(blocks[:, 0], blocks[:, 1], blocks[:, 2])
        centres = zip(xs.tolist(), ys.tolist(), strict=True)
    else:
        centres = ((None, None) for _ in blocks)
    models = [
        Block(row=r, col=c, size=s, x=x, y=y)
        for (r, c, s), (x, y) in zip(blocks.tolist(), centres, strict=True)
    ]
    return [json.loads(m.model_dump_json()) for m in models]


@settings(max_examples=40, deadline=None)
@given(
    data=st.data(),
    occupancy=grids(max_side=40),
    frame=st.sampled_from(FRAMES),
    waypoints=st.booleans(),
)
def test_every_refinement_s_path_is_its_blocks_as_models_would_send_them(
    data: st.DataObject, occupancy: np.ndarray, frame: WorldFrame | None, waypoints: bool
) -> None:
    frame = _framed(frame, occupancy)
    start, goal = data.draw(cells(occupancy)), data.draw(cells(occupancy))
    shape = PathShape(waypoints=waypoints)
    planner = AnytimePlanner(prepare_map(occupancy), PlanningProblem(start, goal))
    for seq, ref in enumerate(planner.refinements(), start=1):
        blocks = ref.path.blocks
        if waypoints:
            blocks = blocks[waypoint_indices(blocks)]
        expected = _blocks(blocks, frame)
        event = answers.stream_refinement_json(ref, frame, 2, seq, 1.5, shape, kept_from=None)
        sent = json.loads(event)
        assert sent["path"] == expected
        assert (sent["seq"], sent["map_version"], sent["cost"]) == (
            seq,
            2,
            pytest.approx(ref.path.cost),
        )
        assert StreamRefinement.model_validate_json(event).model_dump(mode="json") == sent
        plan = answers.plan_json(ref, frame, 3, shape)
        assert json.loads(plan)["path"] == expected
        assert Plan.model_validate_json(plan).model_dump(mode="json") == json.loads(plan)


def test_a_nav_path_has_a_pose_at_each_block_s_centre() -> None:
    occupancy = np.zeros((16, 16))
    occupancy[4:12, 6] = 1.0
    frame = WorldFrame(0.05, (-1.0, -2.0, 0.0), 16, 16)
    *_, optimum = AnytimePlanner(
        prepare_map(occupancy), PlanningProblem((8, 0), (8, 15))
    ).refinements()
    event = answers.stream_refinement_json(optimum, frame, 1, 1, 1.0, PathShape(format="nav_path"))
    sent = NavPathStreamRefinement.model_validate_json(event)
    positions = [(p.pose.position.x, p.pose.position.y) for p in sent.path.poses]
    assert positions == [(b["x"], b["y"]) for b in _blocks(optimum.path.blocks, frame)]


@pytest.mark.parametrize(
    "frame", [None, VoxelFrame(0.1, (-2.0, 0.35, -0.07), (12, 10, 9))], ids=["no frame", "frame"]
)
@pytest.mark.parametrize("waypoints", [False, True])
def test_every_voxel_refinement_s_path_is_its_blocks_as_models_would_send_them(
    frame: VoxelFrame | None, waypoints: bool
) -> None:
    """The hand-written JSON of a voxel map's paths, octree blocks and cells, is what
    **VoxelBlock** models send (centres through the model's own rounding)."""
    blocked = np.zeros((12, 10, 9), dtype=bool)
    blocked[6, :8, :] = True
    cells = np.argwhere(blocked)
    blocks = np.column_stack([cells, np.zeros(len(cells), dtype=np.int64)])
    prepared = prepare_sparse(blocks, np.ones(len(cells)), 0.0, blocked.shape)
    costs = sparse_costs(prepared.forest, CostParameters())
    ends = (0, 0, 0), (11, 0, 0)
    planner = VolumePlanner(prepared.forest, prepared.thresholds, costs, *ends)
    refinements = [
        volume_tree_refinement(prepared.forest, prepared.thresholds, costs, *ends, beta)
        for beta in (0.5, 2.0)
    ] + [r for r in planner.steps() if r is not None]
    assert any(r.path.blocks[:, 3].max() > 1 for r in refinements)  # octree blocks too
    shape = PathShape(waypoints=waypoints)
    for seq, ref in enumerate(refinements, start=1):
        path = ref.path.blocks
        if waypoints:
            path = path[waypoint_indices(path)]
        centres = [None] * len(path) if frame is None else frame.block_centres(path).tolist()
        expected = [
            json.loads(VoxelBlock(voxel=tuple(b[:3]), size=b[3], centre=c).model_dump_json())
            for b, c in zip(path.tolist(), centres, strict=True)
        ]
        event = answers.stream_refinement_json(ref, frame, 1, seq, 1.0, shape)
        assert json.loads(event)["path"] == expected
        assert StreamRefinement.model_validate_json(event).model_dump(mode="json") == json.loads(
            event
        )
        if frame is not None:
            nav = answers.plan_json(
                ref, frame, 1, PathShape(format="nav_path", waypoints=waypoints)
            )
            poses = json.loads(nav)["path"]["poses"]
            assert [[p["pose"]["position"][a] for a in "xyz"] for p in poses] == [
                e["centre"] for e in expected
            ]
