"""The command line as a shell user runs it: every command a process of its own (forked
from one that imported the command line once: ``live.run_command_line``; the terminal,
closed-pipe and serve tests start ``python -m app.cli`` whole), its exit status, its JSON
on stdout, its lines on stderr, the PNG it writes.

``plan`` in this process and ``plan --server`` must print the same plan, the
last refinement of the service's own stream on the same map.
"""

from __future__ import annotations

import itertools
import json
import os
import pty
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from httpx_sse import connect_sse
from live import SOURCE_ROOT, Server, free_port, live_server, run_command_line
from PIL import Image
from test_client import VOXEL_GOAL, VOXEL_START, assert_voxel_path, walled_voxels
from voxel_maps import movingai3d, voxel_optimum

import planner_client
from app.cli import commands
from app.cli.drawing import START_COLOUR
from mapio import VoxelFrame, VoxelMap, WorldFrame, read_map, read_voxel_map
from planner_core import CostParameters, prepare_map
from planner_core.anytime import VolumePlanner
from planner_core.sparse import prepare_sparse, sparse_costs

pytestmark = pytest.mark.slow  # processes of their own: see pyproject's marker

DATA = Path(__file__).parent / "data"
TURTLEBOT = DATA / "turtlebot3_map.pgm"
TURTLEBOT_YAML = DATA / "turtlebot3_map.yaml"
MOVINGAI = DATA / "random-32-32-10.map"
TURTLEBOT_ENDS = ["--start-xy=-2,-0.5", "--goal-xy=1.5,-1.5"]
TURTLEBOT_BODY = {"start": {"x": -2.0, "y": -0.5}, "goal": {"x": 1.5, "y": -1.5}}
CLI_TIMEOUT_S = 300


def qtree_planner(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """``qtree-planner ARGS`` as a process of its own, run to its end."""
    return run_command_line(*args, timeout=CLI_TIMEOUT_S)


def error_line(result: subprocess.CompletedProcess[str]) -> str:
    """The last line on stderr: the error a command ends with."""
    return result.stderr.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    with live_server() as srv:
        yield srv


def last_refinement(server: Server, params: dict[str, str] | None = None) -> dict[str, Any]:
    """The service's own stream on the turtlebot map: its last refinement, as a plan."""
    files = {"file": TURTLEBOT.read_bytes(), "yaml": TURTLEBOT_YAML.read_bytes()}
    with httpx.Client(base_url=server.url, timeout=60) as raw:
        map_id = raw.post("/maps", files=files).json()["id"]
        url = f"/maps/{map_id}/plan/stream"
        with connect_sse(raw, "POST", url, json=TURTLEBOT_BODY, params=params) as source:
            refinements = [sse.json() for sse in source.iter_sse() if sse.event == "refinement"]
        raw.delete(f"/maps/{map_id}")
    stream_only = ("seq", "elapsed_ms", "tree_changes", "kept_from")
    return {k: v for k, v in refinements[-1].items() if k not in stream_only}


def check_progress(stderr: str, plan: dict[str, Any]) -> None:
    """A line per refinement, numbered from 1, then done; the last line's numbers are the plan's."""
    *lines, done = stderr.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == [
        f"refinement {k}" for k in range(1, len(lines) + 1)
    ]
    assert done.startswith(f"done: optimal after {len(lines)} refinements, ")
    assert f"cost {plan['cost']:.6g} (optimal), {plan['vertices']} vertices, " in lines[-1]


# --------------------------------------------------------------------------- serve


def test_no_command_serves() -> None:
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "--port", str(port)],
        cwd=SOURCE_ROOT,
        env={**os.environ, "PYTHONPATH": str(SOURCE_ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    srv = Server(url=f"http://127.0.0.1:{port}", process=process)
    threading.Thread(target=srv.read_stderr, daemon=True).start()
    try:
        srv.wait_status("/healthz", 200)
    finally:
        process.terminate()
        process.wait(timeout=30)


# ---------------------------------------------------------------------------- plan


def test_plan_in_process_prints_the_last_refinement_of_the_stream(server: Server) -> None:
    result = qtree_planner("plan", TURTLEBOT, "--yaml", TURTLEBOT_YAML, *TURTLEBOT_ENDS)
    assert result.returncode == 0, result.stderr
    plan = json.loads(result.stdout)
    assert plan == last_refinement(server)
    assert plan["optimal"] and plan["path"][0]["x"] == -1.975
    check_progress(result.stderr, plan)


def test_plan_on_a_server_prints_the_same_plan_and_deletes_the_map(server: Server) -> None:
    before = httpx.get(f"{server.url}/maps").json()
    args = ["plan", TURTLEBOT, "--yaml", TURTLEBOT_YAML, *TURTLEBOT_ENDS, "--epsilon", "0.6"]
    remote = qtree_planner(*args, "--server", server.url)
    assert remote.returncode == 0, remote.stderr
    local = qtree_planner(*args)
    assert remote.stdout == local.stdout
    plan = json.loads(remote.stdout)
    assert plan == last_refinement(server, {"epsilon": "0.6"})
    check_progress(remote.stderr, plan)
    assert httpx.get(f"{server.url}/maps").json() == before


def test_plan_as_nav_path_waypoints_at_the_cells_centres(server: Server) -> None:
    args = ["plan", TURTLEBOT, "--yaml", TURTLEBOT_YAML, *TURTLEBOT_ENDS]
    shaped = ["--format", "nav-path", "--waypoints"]
    local = qtree_planner(*args, *shaped)
    remote = qtree_planner(*args, *shaped, "--server", server.url)
    assert local.returncode == remote.returncode == 0, local.stderr + remote.stderr
    assert local.stdout == remote.stdout
    nav = json.loads(local.stdout)
    plan = json.loads(qtree_planner(*args).stdout)
    assert {k: v for k, v in nav.items() if k != "path"} == {
        k: v for k, v in plan.items() if k != "path"
    }
    cells = [(b["row"], b["col"]) for b in plan["path"]]
    turns = [
        cell
        for before, cell, after in zip(cells, cells[1:], cells[2:], strict=False)
        if (cell[0] - before[0], cell[1] - before[1]) != (after[0] - cell[0], after[1] - cell[1])
    ]
    frame = WorldFrame(0.05, (-10.0, -10.0, 0.0), 384, 384)
    centres = [frame.cell_centre(*cell) for cell in [cells[0], *turns, cells[-1]]]
    assert nav["path"]["header"] == {"frame_id": "map"}
    poses = nav["path"]["poses"]
    assert [p["header"] for p in poses] == [{"frame_id": "map"}] * len(poses)
    identity = {"x": 0, "y": 0, "z": 0, "w": 1}
    assert [p["pose"]["orientation"] for p in poses] == [identity] * len(poses)
    positions = [(p["pose"]["position"]["x"], p["pose"]["position"]["y"]) for p in poses]
    np.testing.assert_allclose(positions, centres, rtol=0, atol=1e-9)
    assert {p["pose"]["position"]["z"] for p in poses} == {0}


def test_on_a_terminal_the_progress_is_one_line_rewritten(tmp_path: Path) -> None:
    np.save(tmp_path / "open.npy", np.zeros((64, 64)))
    terminal, stderr = pty.openpty()
    try:
        result = subprocess.run(
            [sys.executable, "-m", "app.cli", "plan", tmp_path / "open.npy"]
            + ["--start", "0,0", "--goal", "63,63"],
            cwd=SOURCE_ROOT,
            env={**os.environ, "PYTHONPATH": str(SOURCE_ROOT)},
            stdout=subprocess.PIPE,
            stderr=stderr,
            timeout=CLI_TIMEOUT_S,
        )
        os.close(stderr)
        shown = read_terminal(terminal)
    finally:
        os.close(terminal)
    assert result.returncode == 0 and json.loads(result.stdout)["optimal"]
    refinements = shown.count("\r\x1b[Krefinement ")
    rewritten, done, end = shown.split("\r\n")  # a terminal shows each newline as CR LF
    assert rewritten.startswith("\r\x1b[Krefinement 1: ")
    assert f"\r\x1b[Krefinement {refinements}: " in rewritten
    assert done.startswith(f"done: optimal after {refinements} refinements, ")
    assert end == ""


def read_terminal(terminal: int) -> str:
    """Everything written to a pseudo-terminal whose other side is closed."""
    chunks = []
    while True:
        try:
            chunk = os.read(terminal, 4096)
        except OSError:  # EIO: nothing left, and no writer
            break
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks).decode()


@pytest.mark.parametrize("where", ["here", "server"])
def test_plan_draws_the_map_the_tree_and_the_path(
    server: Server, tmp_path: Path, where: str
) -> None:
    out = tmp_path / "plan.png"
    grid = np.zeros((64, 48))
    grid[20:24, :40] = 1.0
    np.save(tmp_path / "wall.npy", grid)
    on_server = ["--server", server.url] if where == "server" else []
    args = ["--start", "2,3", "--goal", "60,5", "--out", out, *on_server]
    result = qtree_planner("plan", tmp_path / "wall.npy", *args)
    assert result.returncode == 0, result.stderr
    with Image.open(out) as picture:
        picture.load()
        assert (picture.format, picture.mode, picture.size) == ("PNG", "RGB", (48 * 16, 64 * 16))
        assert picture.getpixel((3 * 16 + 8, 2 * 16 + 8)) == START_COLOUR[:3]
        assert picture.getpixel((10 * 16 + 8, 21 * 16 + 8)) == (0, 0, 0)  # the wall, untouched
    path = json.loads(result.stdout)["path"]
    assert all(b["col"] >= 40 for b in path if 20 <= b["row"] < 24)


def test_plan_problems_exit_2_with_the_same_line_here_and_on_a_server(
    server: Server, tmp_path: Path
) -> None:
    cases = [
        (
            ["plan", MOVINGAI, "--start", "4,4", "--goal", "500,5"],
            "goal: goal (500, 5) is outside the map of 32 x 32 cells",
        ),
        (
            ["plan", MOVINGAI, "--start-xy", "1,1", "--goal", "5,5"],
            "start: start is given in metres, but map '{id}' (movingai) has no world frame "
            "(no resolution); give cells as row, col",
        ),
        (
            ["plan", MOVINGAI, "--start", "0,0", "--goal", "5,5", "--format", "nav-path"],
            "format: nav_path needs positions in metres, but map '{id}' (movingai) has no world "
            "frame (no resolution); ask for format=plan",
        ),
        (
            ["plan", MOVINGAI, "--start", "0,0", "--goal", "5,5", "--epsilon", "2"],
            "epsilon: Input should be less than or equal to 1",
        ),
        (
            ["plan", MOVINGAI, "--start", "0,0", "--goal", "5,5", "--deadline", "0"],
            "deadline: Input should be greater than 0",
        ),
    ]
    for args, line in cases:
        here = qtree_planner(*args)
        assert (here.returncode, here.stdout) == (2, ""), here.stderr
        assert error_line(here) == "qtree-planner plan: error: " + line.format(id=MOVINGAI.name)
        remote = qtree_planner(*args, "--server", server.url)
        assert (remote.returncode, remote.stdout) == (2, ""), remote.stderr
        prefix, _, rest = line.partition("{id}")
        assert error_line(remote).startswith("qtree-planner plan: error: " + prefix)
        assert error_line(remote).endswith(rest)


@pytest.fixture(scope="module")
def walled_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The walled voxel map as a ``.3dmap`` file."""
    path = tmp_path_factory.mktemp("voxels") / "walled.3dmap"
    path.write_bytes(movingai3d(walled_voxels()))
    return path


def test_plan_a_voxel_map_here_and_on_a_server_to_the_same_optimum(
    server: Server, walled_file: Path
) -> None:
    before = httpx.get(f"{server.url}/maps").json()
    ends = ["--start", ",".join(map(str, VOXEL_START)), "--goal", ",".join(map(str, VOXEL_GOAL))]
    local = qtree_planner("plan", walled_file, *ends)
    remote = qtree_planner("plan", walled_file, *ends, "--server", server.url)
    assert local.returncode == remote.returncode == 0, local.stderr + remote.stderr
    assert local.stdout == remote.stdout
    plan = json.loads(local.stdout)
    assert plan["optimal"] and plan["feasible"] and plan["vertices"] == walled_voxels().size
    assert plan["cost"] == pytest.approx(voxel_optimum(walled_voxels(), VOXEL_START, VOXEL_GOAL))
    assert {block["size"] for block in plan["path"]} == {1}
    assert_voxel_path(np.array([b["voxel"] for b in plan["path"]]), VOXEL_START, VOXEL_GOAL)
    check_progress(local.stderr, plan)
    check_progress(remote.stderr, plan)
    assert len(local.stderr.splitlines()) > 2  # refinements before the optimum, as streamed
    assert httpx.get(f"{server.url}/maps").json() == before


def test_plan_an_octomap_in_metres_as_nav_path_here_and_on_a_server(server: Server) -> None:
    args = ["plan", DATA / "room.ot", "--start-xy=-0.15,-0.15,-0.05", "--goal-xy=0.35,0.25,0.05"]
    blocks = qtree_planner(*args)
    assert blocks.returncode == 0, blocks.stderr
    nav_args = [*args, "--format", "nav-path"]
    local = qtree_planner(*nav_args)
    remote = qtree_planner(*nav_args, "--server", server.url)
    assert local.returncode == remote.returncode == 0, local.stderr + remote.stderr
    assert local.stdout == remote.stdout
    plan, nav = json.loads(blocks.stdout), json.loads(local.stdout)
    assert plan["optimal"] and plan["feasible"]
    assert_voxel_path(np.array([b["voxel"] for b in plan["path"]]), (2, 2, 1), (7, 6, 2))
    positions = [pose["pose"]["position"] for pose in nav["path"]["poses"]]
    assert [[p["x"], p["y"], p["z"]] for p in positions] == [b["centre"] for b in plan["path"]]
    assert {k: v for k, v in nav.items() if k != "path"} == {
        k: v for k, v in plan.items() if k != "path"
    }


def test_voxel_plan_problems_exit_2_with_the_same_line_here_and_on_a_server(
    server: Server, tmp_path: Path
) -> None:
    small = DATA / "small.3dmap"
    cases = [
        (
            ["plan", small, "--start", "1,0", "--goal", "5,4,2"],
            "start: start has 2 numbers, but map '{id}' is 3-D: give x, y, z",
        ),
        (
            ["plan", small, "--start", "1,0,0", "--goal", "6,4,2"],
            "goal: goal (6, 4, 2) is outside the map of 6 x 5 x 4 voxels",
        ),
        (
            ["plan", small, "--start-xy", "0.1,0.1,0.1", "--goal", "5,4,2"],
            "start: start is given in metres, but map '{id}' (movingai3d) has no world frame "
            "(no resolution); give voxels as x, y, z",
        ),
        (
            ["plan", DATA / "room.ot", "--start-xy=0.1,0.1", "--goal", "5,4,2"],
            "start: start needs a z on a voxel map: give x, y and z",
        ),
        (
            ["plan", MOVINGAI, "--start", "1,1,1", "--goal", "5,5"],
            "start: start has 3 numbers, but map '{id}' is 2-D: give row, col",
        ),
        (
            ["plan", small, "--start", "1,0,0", "--goal", "5,4,2", "--out", tmp_path / "p.png"],
            "--out: a 3-D voxel map's plan is not drawn (the picture is of 2-D maps); "
            "leave --out out",
        ),
        (
            ["plan", small, "--start", "1,0,0", "--goal", "5,4,2", "--yaml", TURTLEBOT_YAML],
            "--yaml: a voxel map has no YAML (its frame is in the file)",
        ),
    ]
    for args, line in cases:
        here = qtree_planner(*args)
        assert (here.returncode, here.stdout) == (2, ""), here.stderr
        assert error_line(here) == "qtree-planner plan: error: " + line.format(id=args[1].name)
        remote = qtree_planner(*args, "--server", server.url)
        assert (remote.returncode, remote.stdout) == (2, ""), remote.stderr
        prefix, _, rest = line.partition("{id}")
        assert error_line(remote).startswith("qtree-planner plan: error: " + prefix)
        assert error_line(remote).endswith(rest)
    assert not (tmp_path / "p.png").exists()


def test_a_voxel_plan_with_no_feasible_path_prints_it_and_exits_1(server: Server) -> None:
    """Voxel (0, 0, 0) of small.3dmap is blocked: the least-obstacle optimum is printed."""
    args = ["plan", DATA / "small.3dmap", "--start", "0,0,0", "--goal", "5,4,2"]
    here = qtree_planner(*args)
    remote = qtree_planner(*args, "--server", server.url)
    assert here.returncode == remote.returncode == 1
    assert here.stdout == remote.stdout
    plan = json.loads(here.stdout)
    assert plan["optimal"] and not plan["feasible"]
    assert plan["path"][0]["voxel"] == [0, 0, 0] and plan["path"][-1]["voxel"] == [5, 4, 2]
    assert (
        error_line(here)
        == error_line(remote)
        == (
            "qtree-planner plan: error: no feasible path: the start (0, 0, 0) is an obstacle: "
            "p = 1 > epsilon = 0.5"
        )
    )


def test_the_services_voxel_paths_as_arrays_are_the_planners_blocks(server: Server) -> None:
    """What ``plan --server`` makes of a voxel path (to draw it), as blocks or as a
    nav_msgs/Path in metres, is the planner's own array: rows ``(x, y, z, size)``."""
    data = (DATA / "room.ot").read_bytes()
    voxels = read_voxel_map(data, max_voxels=None, max_blocks=None)
    prepared = prepare_sparse(voxels.blocks, voxels.probabilities, voxels.default, voxels.shape)
    costs = sparse_costs(prepared.forest, CostParameters())
    start, goal = (2, 2, 1), (7, 6, 2)
    planner = VolumePlanner(prepared.forest, prepared.thresholds, costs, start, goal)
    *_, optimum = (step for step in planner.steps() if step is not None)
    with planner_client.Client(server.url) as client:
        info = client.upload_map(data)
        blocks, _ = client.stream(info.id, start, goal)
        nav, _ = client.stream(info.id, start, goal, format="nav_path")
        client.delete_map(info.id)
    frame = commands._frame(info)
    assert isinstance(frame, VoxelFrame)
    for refinement in (blocks, nav):
        assert refinement.optimal
        np.testing.assert_array_equal(commands._path_blocks(refinement, frame), optimum.path.blocks)


def test_bad_map_files_exit_2(server: Server, tmp_path: Path) -> None:
    truncated = tmp_path / "truncated.pgm"
    truncated.write_bytes(TURTLEBOT.read_bytes()[:1000])
    ends = ["--start", "0,0", "--goal", "1,1"]
    for server_args in ([], ["--server", server.url]):
        result = qtree_planner("plan", truncated, *ends, *server_args)
        assert result.returncode == 2
        assert error_line(result).startswith(
            "qtree-planner plan: error: file: PGM data: a 384x384 image"
        )
    missing = qtree_planner("plan", tmp_path / "nothing.pgm", *ends)
    assert missing.returncode == 2
    assert error_line(missing) == (
        f"qtree-planner plan: error: cannot read MAP '{tmp_path / 'nothing.pgm'}': "
        "No such file or directory"
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--start", "4;4", "--goal", "5,5"],
            "argument --start: expected row,col (x,y,z on a voxel map), got '4;4'",
        ),
        (["--start", "1,2,3,4", "--goal", "5,5"], "argument --start: expected row,col (x,y,z "),
        (["--start-xy", "1", "--goal", "5,5"], "argument --start-xy: expected x,y (x,y,z on a "),
        (
            ["--start", "4,-1", "--goal", "5,5"],
            "argument --start: expected row,col (x,y,z on a voxel map): cell must be at least 0",
        ),
        (["--start", "4,4"], "one of the arguments --goal --goal-xy is required"),
        (["--start", "4,4", "--start-xy=1,1", "--goal", "5,5"], "not allowed with argument"),
        (["--start", "4,4", "--goal", "5,5", "--deadline", "inf"], "argument --deadline: "),
        (["--start", "4,4", "--goal", "5,5", "--format", "xml"], "argument --format: invalid"),
    ],
)
def test_bad_arguments_exit_2_with_the_parsers_message(args: list[str], message: str) -> None:
    result = qtree_planner("plan", MOVINGAI, *args)
    assert (result.returncode, result.stdout) == (2, "")
    assert error_line(result).startswith("qtree-planner plan: error: ")
    assert message in error_line(result)


def test_other_failures_exit_1(tmp_path: Path) -> None:
    ends = ["--start", "0,0", "--goal", "5,5"]
    unreachable = f"http://127.0.0.1:{free_port()}"
    result = qtree_planner("plan", MOVINGAI, *ends, "--server", unreachable)
    assert (result.returncode, result.stdout) == (1, "")
    assert error_line(result).startswith(
        f"qtree-planner plan: error: cannot plan on {unreachable}:"
    )
    unwritable = tmp_path / "no such folder" / "plan.png"
    result = qtree_planner("plan", MOVINGAI, *ends, "--out", unwritable)
    assert result.returncode == 1
    assert error_line(result) == (
        f"qtree-planner plan: error: cannot write '{unwritable}': No such file or directory"
    )


def test_a_reader_that_goes_away_ends_the_command_quietly() -> None:
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "inspect", MOVINGAI],
        cwd=SOURCE_ROOT,
        env={**os.environ, "PYTHONPATH": str(SOURCE_ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert process.stdout is not None
    process.stdout.close()  # like `| head` that has read what it wanted
    _, stderr = process.communicate(timeout=CLI_TIMEOUT_S)
    assert (process.returncode, stderr) == (1, "")


# ------------------------------------------------------------------------- inspect


def test_inspect_says_what_was_read_and_what_preparing_costs() -> None:
    result = qtree_planner("inspect", TURTLEBOT, "--yaml", TURTLEBOT_YAML)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    loaded = read_map(TURTLEBOT.read_bytes(), TURTLEBOT_YAML.read_bytes())
    pmap = prepare_map(loaded.occupancy)
    table = pmap.block_costs(CostParameters()).nbytes
    assert lines[:4] == [
        f"map:        {TURTLEBOT} with {TURTLEBOT_YAML}",
        "format:     ros_map_server",
        "size:       384 x 384 cells (147456)",
        "frame:      0.05 m per cell, origin (-10, -10, 0), x in [-10, 9.2) m, y in [-10, 9.2) m",
    ]
    histogram = dict(line.rsplit(maxsplit=2)[0].strip().rsplit(maxsplit=1) for line in lines[5:17])
    assert histogram == {
        "p = 0": "7939",
        "0.0 < p < 0.1": "0",
        **{f"{k / 10:.1f} <= p < {(k + 1) / 10:.1f}": "0" for k in range(1, 10) if k != 5},
        "0.5 <= p < 0.6": "138722",
        "p = 1": "795",
    }
    assert (
        lines[17] == "quadtree:   8 levels; 2 x 2 tiles of 256 x 256 cells (512 x 512 with padding)"
    )
    assert lines[18].startswith("prepare:    ")
    assert lines[18].endswith(
        f" s, {pmap.nbytes / 2**20:.1f} MiB (information tables, thresholds, uniform blocks)"
    )
    assert lines[19].endswith(f" s, {table / 2**20:.1f} MiB per (epsilon, lambda1, lambda2)")
    assert len(lines) == 20


def _octree_counts(voxels: VoxelMap, side: int = 4) -> tuple[int, int, int]:
    """On the dense box of a map of single voxels, tiles of ``side``: the nodes holding a
    block (the blocks and their ancestors), those of them whose real voxels differ, and
    the leaves of the tree split wherever blocked and free voxels mix."""
    assert (voxels.blocks[:, 3] == 0).all()
    dense = voxels.dense(voxels.total_voxels)
    blocked = dense > 0.5
    nodes = mixed = 0
    size = side
    while size:
        for corner in {tuple(int(c) for c in v) for v in voxels.blocks[:, :3] // size * size}:
            box = dense[tuple(slice(c, c + size) for c in corner)]
            nodes += 1
            mixed += int(box.min() != box.max())
        size //= 2

    def pure_leaves(corner: tuple[int, ...], size: int) -> int:
        box = blocked[tuple(slice(c, c + size) for c in corner)]
        if box.size == 0:
            return 0
        if box.all() or not box.any():
            return 1
        half = size // 2
        return sum(
            pure_leaves(tuple(c + o for c, o in zip(corner, offset, strict=True)), half)
            for offset in itertools.product((0, half), repeat=3)
        )

    pure = sum(
        pure_leaves(corner, side)
        for corner in itertools.product(*(range(0, n, side) for n in voxels.shape))
    )
    return nodes, mixed, pure


def test_inspect_says_what_a_voxel_map_holds() -> None:
    # small.3dmap: 13 blocked voxels in a 6 x 5 x 4 box, listed once each (one twice).
    result = qtree_planner("inspect", DATA / "small.3dmap")
    assert result.returncode == 0, result.stderr
    nodes, mixed, pure = _octree_counts(
        read_voxel_map((DATA / "small.3dmap").read_bytes(), max_voxels=None, max_blocks=None)
    )
    tenths = [
        f"  {k / 10:.1f} <= p < {(k + 1) / 10:.1f}            0    0.0 %" for k in range(1, 10)
    ]
    shown = [
        re.sub(r"[\d.]+ s, [\d.]+ [KMG]?i?B", "_ s, _", line) for line in result.stdout.splitlines()
    ]
    shown = [re.sub(r"cost table [\d.]+ [KMG]?i?B", "cost table _", line) for line in shown]
    assert shown == [
        f"map:        {DATA / 'small.3dmap'}",
        "format:     movingai3d",
        "size:       6 x 5 x 4 voxels (120)",
        "frame:      none (voxels only; no points in metres)",
        "occupancy:",
        "  p = 0                   107   89.2 %",
        "  0.0 < p < 0.1             0    0.0 %",
        *tenths,
        "  p = 1                    13   10.8 %",
        "blocks:     13 cubes of one probability, side 1; p = 0 in the other 107 voxels; "
        "0.5 KiB, 4.33 bytes per voxel of the box",
        "octree:     tiles holding more than one value: 16^3 1 of 1 (100.0 %), "
        "32^3 1 of 1 (100.0 %), 64^3 1 of 1 (100.0 %)",
        f"prepare:    _ s, _ ({nodes} nodes: the blocks and their ancestors, {mixed} mixed), "
        f"cost table _ ({pure} epsilon-pure blocks, 1 free component)",
        "plan:       qtree-planner plan, here or on a service (--server), with voxels --start "
        "X,Y,Z --goal X,Y,Z; in Python, planner_core.anytime.VolumePlanner",
    ]


def test_inspect_an_octomap_and_broken_voxel_maps(tmp_path: Path) -> None:
    room = read_voxel_map((DATA / "room.ot").read_bytes(), max_voxels=None, max_blocks=None)
    result = qtree_planner("inspect", DATA / "room.ot")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[1:4] == [
        "format:     octomap_ot",
        "size:       11 x 8 x 5 voxels (440)",
        "frame:      0.1 m per voxel, origin (-0.4, -0.4, -0.2), "
        "x in [-0.4, 0.7) m, y in [-0.4, 0.4) m, z in [-0.2, 0.3) m",
    ]
    counts = {line.rsplit(maxsplit=2)[0].strip().rsplit(maxsplit=1)[0]: int(line.split()[-3])
              for line in lines[5:17]}  # fmt: skip
    dense = room.dense(max_voxels=440)
    assert sum(counts.values()) == 440
    assert counts["0.5 <= p < 0.6"] == int(((dense >= 0.5) & (dense < 0.6)).sum())
    assert lines[17].startswith(f"blocks:     {len(room.blocks)} cubes of one probability, ")
    assert f"p = 0.5 in the other {440 - room.count_voxels().in_blocks} voxels" in lines[17]
    assert lines[-1] == (
        "plan:       qtree-planner plan, here or on a service (--server), with voxels --start "
        "X,Y,Z --goal X,Y,Z or metres --start-xy=X,Y,Z --goal-xy=X,Y,Z; in Python, "
        "planner_core.anytime.VolumePlanner"
    )

    cases = [
        (
            ["inspect", DATA / "room.ot", "--yaml", TURTLEBOT_YAML],
            "--yaml: a voxel map has no YAML",
        ),
        (["inspect", tmp_path / "huge.3dmap"], "file: voxel map is 100000x100000x100000 = "),
        (["inspect", tmp_path / "broken.3dmap"], "file: "),
    ]
    (tmp_path / "huge.3dmap").write_text("voxel 100000 100000 100000\n1 2 3\n")
    (tmp_path / "broken.3dmap").write_text("voxel 4 4 4\n1 2 9\n")
    for args, start in cases:
        result = qtree_planner(*args)
        assert (result.returncode, result.stdout) == (2, ""), result.stderr
        assert error_line(result).startswith("qtree-planner inspect: error: " + start)


def test_inspect_a_map_without_a_frame_and_a_broken_one(tmp_path: Path) -> None:
    result = qtree_planner("inspect", MOVINGAI)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[1:4] == [
        "format:     movingai",
        "size:       32 x 32 cells (1024)",
        "frame:      none (cells only; no points in metres)",
    ]
    broken = tmp_path / "broken.map"
    broken.write_text("type octile\nheight 2\nwidth 2\nmap\n..\n")
    result = qtree_planner("inspect", broken)
    assert (result.returncode, result.stdout) == (2, "")
    assert error_line(result).startswith("qtree-planner inspect: error: file: ")
