"""planner_client's decisions that a well-behaved service never provokes: a repeated or
skipped refinement, an ``event: error``, a Retry-After given as a date, the end of the
reconnection attempts, points that are not points.

The client's behaviour against real services is tests/test_client.py.
"""

from __future__ import annotations

import dataclasses
import json
from datetime import UTC, datetime, timedelta
from email.utils import format_datetime

import httpx
import pytest
from httpx_sse import ServerSentEvent

from planner_client import (
    XY,
    ApiError,
    Block,
    Cell,
    Done,
    MapChanged,
    MapInfo,
    Refinement,
    Settled,
    Voxel,
    VoxelBlock,
)
from planner_client._protocol import (
    BUSY_RETRIES,
    MAX_RETRY_AFTER_S,
    RECONNECTS,
    StreamResume,
    point_json,
    retry_after,
)

PLAN = {
    "beta": None,
    "tree": {"kind": "T_W", "beta": None, "rule": None},
    "vertices": 4,
    "compression": 1.0,
    "cost": 0.002,
    "feasible": True,
    "optimal": True,
    "epsilon_obstacles": 0,
    "path": [{"row": 0, "col": 0, "size": 1, "x": None, "y": None}],
}


def refinement(seq: int, version: int = 1, seed: int | None = None) -> ServerSentEvent:
    data = {**PLAN, "tree_changes": None, "seq": seq, "elapsed_ms": 1.0, "added_later": True}
    kept_from = seed if seq == 1 else None
    data = json.dumps({**data, "map_version": version, "kept_from": kept_from})
    suffix = "" if seed is None else f"-{seed}"
    return ServerSentEvent(event="refinement", data=data, id=f"{version}-{seq}{suffix}")


def map_changed(version: int, previous: int) -> ServerSentEvent:
    region = {"top": 1, "left": 2, "height": 3, "width": 4}
    data = json.dumps({"version": version, "previous_version": previous, "region": region})
    return ServerSentEvent(event="map", data=data, id=f"{version}-0")


def test_repeated_refinements_are_dropped_and_a_gap_is_an_error() -> None:
    resume = StreamResume({"start": [0, 0], "goal": [1, 1]}, {}, None)
    assert isinstance(resume.accept(refinement(1), 200), Refinement)
    assert resume.accept(refinement(1), 200) is None
    second = resume.accept(refinement(2), 200)
    assert isinstance(second, Refinement) and second.seq == 2
    assert resume.request()["headers"] == {"Last-Event-ID": "1-2"}
    with pytest.raises(ApiError) as caught:
        resume.accept(refinement(4), 200)
    assert (caught.value.status, caught.value.detail) == (
        200,
        "the stream went from refinement 2 to 4",
    )


def test_a_version_begun_from_the_last_optimum_is_resumed_by_an_id_naming_it() -> None:
    """The service's ids on such a version are ``v-k-u`` (u: the version whose optimum came
    first, its ``kept_from``); the client sends them back so, until the next map event."""
    resume = StreamResume({"start": [0, 0], "goal": [1, 1], "follow": True}, {}, None)
    resume.accept(refinement(1), 200)
    resume.accept(map_changed(2, 1), 200)
    incumbent = resume.accept(refinement(1, version=2, seed=1), 200)
    assert isinstance(incumbent, Refinement) and incumbent.kept_from == 1
    assert resume.request()["headers"] == {"Last-Event-ID": "2-1-1"}
    optimum = resume.accept(refinement(2, version=2, seed=1), 200)
    assert isinstance(optimum, Refinement) and optimum.kept_from is None
    assert resume.request()["headers"] == {"Last-Event-ID": "2-2-1"}
    resume.accept(map_changed(3, 2), 200)
    assert resume.request()["headers"] == {"Last-Event-ID": "3-0"}


def test_a_map_event_starts_the_count_again_and_a_silent_version_change_is_an_error() -> None:
    resume = StreamResume({"start": [0, 0], "goal": [1, 1]}, {}, None)
    assert resume.request()["headers"] == {}
    resume.accept(refinement(1), 200)
    resume.accept(refinement(2), 200)
    changed = resume.accept(map_changed(3, 1), 200)
    assert changed == MapChanged(version=3, previous_version=1, region=(1, 2, 3, 4))
    assert resume.request()["headers"] == {"Last-Event-ID": "3-0"}
    assert resume.accept(map_changed(3, 1), 200) is None  # sent again after a reconnection
    first = resume.accept(refinement(1, version=3), 200)
    assert isinstance(first, Refinement) and (first.map_version, first.seq) == (3, 1)
    assert resume.accept(refinement(1, version=3), 200) is None
    assert resume.request()["headers"] == {"Last-Event-ID": "3-1"}
    with pytest.raises(ApiError) as caught:
        resume.accept(refinement(2, version=4), 200)
    assert caught.value.detail == "the stream went from map version 3 to 4 without an event: map"
    settled = '{"reason":"optimal","map_version":3,"refinements":1,"elapsed_ms":4}'
    assert resume.accept(ServerSentEvent(event="settled", data=settled), 200) == Settled(
        reason="optimal", map_version=3, refinements=1, elapsed_ms=4
    )


def test_error_events_are_api_errors_unless_the_planner_died_and_unknown_events_skip() -> None:
    resume = StreamResume({}, {}, None)
    assert resume.accept(ServerSentEvent(event="progress", data="{}"), 200) is None
    problem = {"type": "about:blank", "title": "Internal Server Error", "status": 500}
    problem["detail"] = "planning failed; see the service log"
    with pytest.raises(ApiError) as caught:
        resume.accept(ServerSentEvent(event="error", data=json.dumps(problem)), 200)
    assert (caught.value.status, caught.value.detail, caught.value.field) == (
        500,
        "planning failed; see the service log",
        None,
    )
    assert caught.value.problem == problem
    died = {**problem, "title": "Service Unavailable", "status": 503, "last_event_id": "1-0"}
    died["detail"] = "the planner process died during the stream; resume with Last-Event-ID"
    assert resume.accept(ServerSentEvent(event="error", data=json.dumps(died)), 200) is None
    done = resume.accept(
        ServerSentEvent(event="done", data='{"reason":"deadline","refinements":0,"elapsed_ms":2}'),
        200,
    )
    assert done == Done(reason="deadline", refinements=0, elapsed_ms=2)


def test_a_done_for_shutdown_is_not_the_end_of_the_stream() -> None:
    resume = StreamResume({}, {}, None)
    resume.accept(refinement(1), 200)
    shutdown = '{"reason":"shutdown","refinements":1,"elapsed_ms":5}'
    assert resume.accept(ServerSentEvent(event="done", data=shutdown), 200) is None
    assert resume.request()["headers"] == {"Last-Event-ID": "1-1"}


def test_reconnections_back_off_then_the_last_error_is_raised() -> None:
    resume = StreamResume({}, {}, None)
    error = httpx.ConnectError("refused")
    delays = [resume.failed(error) for _ in range(RECONNECTS)]
    assert delays == [0.25, 0.5, 1.0, 2.0, 4.0, 4.0, 4.0, 4.0]
    with pytest.raises(httpx.ConnectError):
        resume.failed(error)


def test_a_refinement_resets_the_failures() -> None:
    resume = StreamResume({}, {}, None)
    resume.failed(httpx.ReadError("cut"))
    assert resume.reconnecting
    resume.accept(refinement(1), 200)
    assert not resume.reconnecting


def test_the_first_request_sends_the_deadline_as_given_later_ones_what_is_left() -> None:
    resume = StreamResume({"start": [0, 0]}, {"format": "nav_path"}, 0)
    first = resume.request()
    assert first == {
        "json": {"start": [0, 0], "deadline": 0},
        "params": {"format": "nav_path"},
        "headers": {},
    }
    assert resume.request()["json"]["deadline"] == 0.001


def busy(headers: dict[str, str], status: int = 503) -> httpx.Response:
    return httpx.Response(status, headers=headers)


def test_retry_after_in_seconds_or_as_a_date_within_bounds() -> None:
    assert retry_after(busy({"Retry-After": "3"}), 0) == 3.0
    assert retry_after(busy({"Retry-After": "3"}), BUSY_RETRIES) is None
    assert retry_after(busy({"Retry-After": "3"}, status=429), 0) is None
    assert retry_after(busy({}), 0) is None
    assert retry_after(busy({"Retry-After": "soon"}), 0) is None
    assert retry_after(busy({"Retry-After": "86400"}), 0) == MAX_RETRY_AFTER_S
    later = format_datetime(datetime.now(UTC) + timedelta(seconds=20), usegmt=True)
    assert 15.0 < retry_after(busy({"Retry-After": later}), 0) <= 20.0
    past = format_datetime(datetime.now(UTC) - timedelta(seconds=20), usegmt=True)
    assert retry_after(busy({"Retry-After": past}), 0) == 0.0


def test_points_as_the_api_takes_them() -> None:
    assert point_json((4, 5), "start") == [4, 5]
    assert point_json(Cell(row=4, col=5), "start") == [4, 5]
    assert point_json(XY(-2, 0.5), "goal") == {"x": -2.0, "y": 0.5}
    assert point_json({"x": 1, "y": 2}, "goal") == {"x": 1.0, "y": 2.0}
    for wrong in ((4.5, 5), (4,), "4,5", 7, (1, 2, 3, 4), (1, 2, 3.0)):
        with pytest.raises(TypeError, match="must be \\(row, col\\) with integers"):
            point_json(wrong, "start")  # type: ignore[arg-type]


def test_voxels_and_metres_with_a_z_as_the_api_takes_them() -> None:
    assert point_json(Voxel(x=4, y=5, z=6), "start") == [4, 5, 6]
    assert point_json((4, 5, 6), "start") == point_json([4, 5, 6], "start") == [4, 5, 6]
    assert point_json(XY(-2, 0.5, 1), "goal") == {"x": -2.0, "y": 0.5, "z": 1.0}
    assert point_json({"x": 1, "y": 2, "z": -3}, "goal") == {"x": 1.0, "y": 2.0, "z": -3.0}
    with pytest.raises(TypeError, match="or \\(x, y, z\\) on a voxel map"):
        point_json((4, 5, 6.5), "goal")


def test_a_voxel_maps_path_is_voxel_blocks_and_a_grids_is_blocks() -> None:
    voxel_path = [
        {"voxel": [0, 0, 0], "size": 1, "centre": [0.05, 0.05, 0.05]},
        {"voxel": [4, 0, 0], "size": 4, "centre": None, "added_later": 1},
    ]
    data = {**PLAN, "path": voxel_path, "tree_changes": None, "seq": 1, "elapsed_ms": 1.0}
    voxels = Refinement.from_json(data)
    assert voxels.path == [
        VoxelBlock(voxel=Voxel(0, 0, 0), size=1, centre=(0.05, 0.05, 0.05)),
        VoxelBlock(voxel=Voxel(4, 0, 0), size=4, centre=None),
    ]
    assert voxels.path[1].voxel.x == 4
    cells = Refinement.from_json({**data, "path": PLAN["path"]})
    assert cells.path == [Block(row=0, col=0, size=1, x=None, y=None)]


def test_map_info_of_a_voxel_map_and_of_a_grid_from_before_depth_existed() -> None:
    info = {
        "id": "a1",
        "name": None,
        "height": 896,
        "width": 390,
        "levels": 8,
        "tiles": [4, 2],
        "resolution": None,
        "origin": None,
        "source_format": "movingai",
        "created_at": "2025-01-01T12:10:00Z",
        "prepared": True,
    }
    grid = MapInfo.from_json(info)
    assert (grid.version, grid.depth, grid.tiles) == (1, None, (4, 2))
    voxels = {**info, "depth": 255, "tiles": [4, 2, 1], "origin": [0.5, -1.0, 2.0]}
    volume = MapInfo.from_json({**voxels, "source_format": "movingai3d"})
    assert (volume.depth, volume.tiles, volume.origin) == (255, (4, 2, 1), (0.5, -1.0, 2.0))
    # The fields are the schema's, in its order (depth after width), and a grid's MapInfo
    # is made as before, without a depth.
    names = [field.name for field in dataclasses.fields(MapInfo)]
    assert names[3:7] == ["height", "width", "depth", "levels"]
    fields = {name: getattr(grid, name) for name in names if name != "depth"}
    assert MapInfo(**fields) == grid


def test_an_error_answer_that_is_not_a_problem() -> None:
    response = httpx.Response(502, text="<html>\nBad Gateway</html>")
    error = ApiError.from_response(response)
    assert (error.status, error.detail, error.field, error.problem) == (502, "<html>", None, {})
    assert repr(error) == "ApiError(status=502, field=None, detail='<html>')"
