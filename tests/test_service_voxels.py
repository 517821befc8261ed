"""3-D voxel maps through the service (issue 23): upload, describe, stream, resume, plan.

Every request goes through the ASGI app in process, with real planner processes. The
maps are ``.3dmap`` texts made here and the OctoMap files of ``tests/data``; the optimum
of every stream is checked against scipy's Dijkstra on the 6-connected voxel graph
(``tests/reference.py``), with the paper's cell costs.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import reference
from PIL import Image
from test_mapfiles import DATA
from test_service_maps import Client, assert_invalid, assert_problem, serve
from test_service_plans import parse_sse
from voxel_maps import gapped, movingai3d, voxel_optimum

from app.prepared import read_arrays
from app.settings import Settings
from mapio import DEFAULT_MAX_BLOCKS, DEFAULT_MAX_VOXELS, read_voxel_map
from planner_core import CostParameters
from planner_core.sparse import SparseCosts, SparseMap, prepare_sparse, sparse_costs

SHAPE = (40, 24, 20)
START, GOAL = (2, 3, 4), (37, 20, 15)


def _walled() -> np.ndarray:
    """A 40 x 24 x 20 volume: a wall at x = 20 with a gap in one corner, a pillar, noise."""
    blocked = np.zeros(SHAPE, dtype=bool)
    blocked[20, :, :] = True
    blocked[20, 18:, 14:] = False
    blocked[8:12, 4:20, 2:18] = True
    rng = np.random.default_rng(23)
    blocked |= rng.uniform(size=SHAPE) < 0.02
    blocked[START] = blocked[GOAL] = False
    return blocked


def _upload(client: Client, data: bytes, filename: str = "walled.3dmap") -> dict[str, Any]:
    response = client.post("/maps", files={"file": (filename, data, "application/octet-stream")})
    assert response.status_code == 201, response.text
    return response.json()


def _refinements(text: str) -> list[dict[str, Any]]:
    return [json.loads(e["data"]) for e in parse_sse(text) if e.get("event") == "refinement"]


def _done(text: str) -> dict[str, Any]:
    (done,) = [json.loads(e["data"]) for e in parse_sse(text) if e.get("event") == "done"]
    return done


def _stream(client: Client, map_id: str, start: tuple, goal: tuple, **headers: str) -> str:
    query = f"start={','.join(map(str, start))}&goal={','.join(map(str, goal))}"
    response = client.get(f"/maps/{map_id}/plan/stream?{query}", headers=headers)
    assert response.status_code == 200, response.text
    return response.text


def _assert_voxel_path(path: list[dict[str, Any]], start: tuple, goal: tuple) -> None:
    """A T_W path: unit voxels from start to goal, each a face neighbour of the last."""
    voxels = np.array([block["voxel"] for block in path])
    assert all(block["size"] == 1 for block in path)
    assert tuple(voxels[0]) == start and tuple(voxels[-1]) == goal
    assert (np.abs(np.diff(voxels, axis=0)).sum(axis=1) == 1).all()


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


@pytest.fixture(scope="module")
def walled(client: Client) -> dict[str, Any]:
    return _upload(client, movingai3d(_walled()))


def test_a_voxel_map_is_described_with_its_depth(client: Client, walled: dict) -> None:
    assert {k: v for k, v in walled.items() if k not in ("id", "created_at")} == {
        "version": 1,
        "name": "walled.3dmap",
        "height": 40,
        "width": 24,
        "depth": 20,
        "levels": 4,
        "tiles": [3, 2, 2],
        "resolution": None,
        "origin": None,
        "source_format": "movingai3d",
        "prepared": True,
    }
    assert client.get(f"/maps/{walled['id']}").json() == walled
    assert walled in client.get("/maps").json()["maps"]


def test_the_stream_refines_to_the_scipyvoxel_optimum(client: Client, walled: dict) -> None:
    """Costs never rise (Theorem 1), a path is feasible exactly when J < M (Prop. 2), and
    the last refinement is T_W's optimum at scipy's cost."""
    text = _stream(client, walled["id"], START, GOAL)
    refinements = _refinements(text)
    costs = [r["cost"] for r in refinements]
    assert costs == sorted(costs, reverse=True)
    assert [r["seq"] for r in refinements] == list(range(1, len(refinements) + 1))
    last = refinements[-1]
    assert last["optimal"] and last["feasible"] and last["tree"]["kind"] == "T_W"
    assert last["cost"] == pytest.approx(voxel_optimum(_walled(), START, GOAL), rel=1e-9)
    assert last["vertices"] == 40 * 24 * 20
    _assert_voxel_path(last["path"], START, GOAL)
    params = CostParameters()
    _, big_m = reference.reference_cell_costs(
        _walled().astype(float), params.epsilon, params.lambda1, params.lambda2
    )
    assert all(r["feasible"] == (r["cost"] < big_m) for r in refinements)
    assert _done(text)["reason"] == "optimal"


def test_trees_come_first_where_the_finest_search_is_long(client: Client) -> None:
    """Abstract paths on growing trees, then T_W's optimum; the first feasible one well
    before it, on a tree of far fewer vertices than the map's cells: a 96 x 96 x 48 box
    walled at x = 48 but for a gap in its far corner, from one side to the other."""
    blocked = np.zeros((96, 96, 48), dtype=bool)
    blocked[48, :88, :] = blocked[48, 88:, :40] = True
    info = _upload(client, movingai3d(blocked), "detour.3dmap")
    start, goal = (0, 0, 0), (95, 0, 0)
    refinements = _refinements(_stream(client, info["id"], start, goal))
    kinds = [r["tree"]["kind"] for r in refinements]
    assert kinds[0] == "T_beta" and kinds[-1] == "T_W" and "refined" in kinds
    costs = [r["cost"] for r in refinements]
    assert costs == sorted(costs, reverse=True)
    first = next(r for r in refinements if r["feasible"])
    assert not first["optimal"] and first["vertices"] < blocked.size // 100
    assert refinements[-1]["cost"] == pytest.approx(voxel_optimum(blocked, start, goal), rel=1e-9)
    _assert_voxel_path(refinements[-1]["path"], start, goal)


def test_tree_changes_rebuild_every_octree_the_stream_sent(client: Client) -> None:
    """Replaying new and removed leaves gives trees of ``vertices`` leaves that tile the
    box: octree blocks on their own grid, their volumes summing to the map's voxels."""
    info = _upload(client, movingai3d(gapped()), "gapped.3dmap")
    query = "start=0,0,0&goal=63,0,0&tree_changes=true"
    text = client.get(f"/maps/{info['id']}/plan/stream?{query}").text
    leaves: set[tuple[int, int, int, int]] = set()
    trees = [r for r in _refinements(text) if r["tree"]["kind"] != "T_W"]
    assert trees and trees[0]["tree_changes"]["complete"]
    for refinement in trees:
        changes = refinement["tree_changes"]
        assert not changes["omitted"]
        new, removed = changes["new"], changes["removed"]
        gone = set(zip(removed["x"], removed["y"], removed["z"], removed["size"], strict=True))
        assert gone <= leaves
        leaves -= gone
        leaves |= set(zip(new["x"], new["y"], new["z"], new["size"], strict=True))
        assert len(leaves) == refinement["vertices"]
        assert all(x % s == y % s == z % s == 0 for x, y, z, s in leaves)
        volume = sum(min(s, 64 - x) * min(s, 64 - y) * min(s, 32 - z) for x, y, z, s in leaves)
        assert volume == 64 * 64 * 32


def test_a_voxel_maps_picture_is_a_slice(client: Client, walled: dict) -> None:
    image = client.get(f"/maps/{walled['id']}/image.png?z=5")
    assert image.status_code == 200, image.text
    grey = np.asarray(Image.open(io.BytesIO(image.content)))
    assert grey.shape == (40, 24)
    assert np.array_equal(grey == 0, _walled()[:, :, 5]) and set(np.unique(grey)) == {0, 255}
    assert_invalid(client.get(f"/maps/{walled['id']}/image.png"), "z")
    assert_invalid(client.get(f"/maps/{walled['id']}/image.png?z=20"), "z")
    assert_invalid(client.get("/maps/demo/image.png?z=0"), "z")


def test_a_resumed_stream_sends_the_refinements_after_the_last_event(client: Client) -> None:
    info = _upload(client, movingai3d(gapped()), "gapped.3dmap")
    start, goal = (0, 0, 0), (63, 0, 0)
    whole = _refinements(_stream(client, info["id"], start, goal))
    resumed = _refinements(_stream(client, info["id"], start, goal, **{"Last-Event-ID": "1-3"}))
    assert len(whole) > 4

    def without_time(refinements: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "elapsed_ms"} for r in refinements]

    assert without_time(resumed) == without_time(whole[3:])


def test_one_plan_on_the_finest_tree_is_the_streams_optimum(client: Client, walled: dict) -> None:
    body = {"start": list(START), "goal": list(GOAL)}
    plan = client.post(f"/maps/{walled['id']}/plan", json=body)
    assert plan.status_code == 200, plan.text
    plan = plan.json()
    assert plan["optimal"] and plan["cost"] == pytest.approx(voxel_optimum(_walled(), START, GOAL))
    _assert_voxel_path(plan["path"], START, GOAL)
    coarse = client.post(f"/maps/{walled['id']}/plan", json={**body, "beta": 1.0}).json()
    assert coarse["tree"] == {"kind": "T_beta", "beta": 1.0, "rule": None}
    assert coarse["vertices"] < plan["vertices"] and not coarse["optimal"]
    voxels = np.array([block["voxel"] for block in coarse["path"]])
    sizes = np.array([block["size"] for block in coarse["path"]])
    assert (voxels % sizes[:, None] == 0).all()  # octree blocks sit on their own grid
    assert coarse["cost"] >= plan["cost"]


def test_no_feasible_path_ends_infeasible_at_the_least_obstaclevoxel_optimum(
    client: Client, walled: dict
) -> None:
    blocked = tuple(int(v) for v in np.argwhere(_walled())[0])
    text = _stream(client, walled["id"], START, blocked)
    last = _refinements(text)[-1]
    assert last["optimal"] and not last["feasible"]
    assert last["cost"] == pytest.approx(voxel_optimum(_walled(), START, blocked), rel=1e-9)
    assert last["infeasible"] == {
        "end": "goal",
        "reason": "goal_occupied",
        "detail": f"the goal {blocked} is an obstacle: p = 1 > epsilon = 0.5",
    }
    assert _done(text)["reason"] == "infeasible"


def test_a_goal_walled_in_is_unreachable(client: Client) -> None:
    pocket = np.zeros((16, 16, 16), dtype=bool)
    pocket[4:9, 4:9, 4:9] = True
    pocket[5:8, 5:8, 5:8] = False  # a hollow cube around (6, 6, 6)
    info = _upload(client, movingai3d(pocket), "pocket.3dmap")
    last = _refinements(_stream(client, info["id"], (0, 0, 0), (6, 6, 6)))[-1]
    assert last["optimal"] and not last["feasible"]
    assert last["infeasible"]["reason"] == "goal_unreachable"
    assert last["cost"] == pytest.approx(voxel_optimum(pocket, (0, 0, 0), (6, 6, 6)), rel=1e-9)


@pytest.mark.parametrize(
    ("query", "field", "fragment"),
    [
        ("start=1,1&goal=2,2,2", "start", "start has 2 numbers, but map"),
        ("start=1,1,1&goal=40,0,0", "goal", "goal (40, 0, 0) is outside the map of 40 x 24 x 20"),
        ("start=1,1,1&goal=2,2,2,2", "goal", "x,y,z on a voxel map), got '2,2,2,2'"),
        ("start_xy=1,1,1&goal=2,2,2", "start_xy", "has no world frame"),
    ],
)
def test_bad_points_on_a_voxel_map_are_422(
    client: Client, walled: dict, query: str, field: str, fragment: str
) -> None:
    body = assert_invalid(client.get(f"/maps/{walled['id']}/plan/stream?{query}"), field)
    assert fragment in json.dumps(body), body


def test_a_2d_map_refuses_three_numbers(client: Client) -> None:
    body = assert_invalid(
        client.post("/maps/demo/plan", json={"start": [1, 1, 1], "goal": [2, 2]}), "start"
    )
    assert body["reason"] == "start has 3 numbers, but map 'demo' is 2-D: give row, col"


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("PATCH", ""),
        ("GET", "/abstraction"),
    ],
)
def test_what_takes_2d_grids_only_is_refused_on_a_voxel_map(
    client: Client, walled: dict, method: str, path: str
) -> None:
    response = client.request(
        method, f"/maps/{walled['id']}{path}", json={"top": 0, "left": 0, "values": [[1.0]]}
    )
    body = assert_invalid(response, "map_id")
    assert "3-D voxel map (movingai3d)" in body["reason"]
    assert client.get(f"/maps/{walled['id']}").json()["version"] == 1


def test_an_octomap_plans_in_metres_and_answers_nav_path_with_z(client: Client) -> None:
    data = (DATA / "room.ot").read_bytes()
    voxels = read_voxel_map(data, max_voxels=None, max_blocks=None)
    info = _upload(client, data, "room.ot")
    frame = voxels.frame
    assert frame is not None
    assert (info["depth"], info["resolution"], info["source_format"]) == (
        voxels.shape[2],
        frame.resolution,
        "octomap_ot",
    )
    assert info["origin"] == list(frame.origin)
    free = np.argwhere(voxels.dense(10**6) <= 0.5)
    start, goal = (tuple(int(v) for v in free[i]) for i in (0, -1))
    (sx, sy, sz), (gx, gy, gz) = frame.voxel_centre(*start), frame.voxel_centre(*goal)
    body = {"start": {"x": sx, "y": sy, "z": sz}, "goal": {"x": gx, "y": gy, "z": gz}}
    plan = client.post(f"/maps/{info['id']}/plan", json=body).json()
    by_cells = client.post(
        f"/maps/{info['id']}/plan", json={"start": list(start), "goal": list(goal)}
    ).json()
    assert plan == by_cells
    assert plan["path"][0]["centre"] == pytest.approx([sx, sy, sz])
    nav = client.post(f"/maps/{info['id']}/plan?format=nav_path", json=body)
    assert nav.status_code == 200, nav.text
    poses = [p["pose"]["position"] for p in nav.json()["path"]["poses"]]
    assert [[p["x"], p["y"], p["z"]] for p in poses] == [b["centre"] for b in plan["path"]]
    assert_invalid(
        client.post(
            f"/maps/{info['id']}/plan", json={"start": {"x": sx, "y": sy}, "goal": body["goal"]}
        ),
        "start",
    )


def test_voxel_limits_refuse_before_reading_and_store_nothing() -> None:
    settings = Settings(max_blocks_per_map=10)
    with serve(settings) as c:
        before = c.get("/maps").json()
        huge = c.post("/maps", files={"file": ("huge.3dmap", b"voxel 100000 100000 100000\n")})
        assert "over the limit of 68719476736 voxels" in assert_problem(huge, 413)["detail"]
        many = c.post("/maps", files={"file": ("many.3dmap", movingai3d(_walled()))})
        assert "QTREE_MAX_BLOCKS_PER_MAP" in assert_problem(many, 413)["detail"]
        assert c.get("/maps").json() == before


def test_the_voxel_limits_default_to_mapios() -> None:
    settings = Settings()
    assert (settings.max_voxels_per_map, settings.max_blocks_per_map) == (
        DEFAULT_MAX_VOXELS,
        DEFAULT_MAX_BLOCKS,
    )


def test_a_voxel_map_is_prepared_once_into_files_every_process_maps(
    client: Client, walled: dict
) -> None:
    """Its tables and default cost table are written beside its blocks, as a grid's are, and
    read back bit for bit; QTREE_MAX_PREPARED_BYTES counts those files."""
    planning = client.app.state.planning
    key = planning.store.get(walled["id"]).key
    files = planning.files
    voxels = read_voxel_map(movingai3d(_walled()), max_voxels=None, max_blocks=None)
    prepared = prepare_sparse(voxels.blocks, voxels.probabilities, voxels.default, voxels.shape)
    costs = sparse_costs(prepared.forest, CostParameters())
    mapped = SparseMap.from_arrays(read_arrays(files.volume_folder(key)))
    mapped_costs = SparseCosts.from_arrays(
        read_arrays(files.costs_folder(key, CostParameters())), mapped.forest
    )
    for name, array in {**prepared.to_arrays(), **costs.to_arrays()}.items():
        stored = {**mapped.to_arrays(), **mapped_costs.to_arrays()}[name]
        np.testing.assert_array_equal(stored, array, err_msg=name)
    written = [
        files.voxels_path(key),
        *files.volume_folder(key).iterdir(),
        *files.costs_folder(key, CostParameters()).iterdir(),
    ]
    assert planning.prepared[key] == sum(path.stat().st_size for path in written)
