"""``qtree-planner plan`` and ``qtree-planner inspect``: a map file planned or described from
the shell.

``plan`` plans in this process with :mod:`planner_core` (the map read with
:func:`mapio.read_map`; a 3-D voxel map with :func:`mapio.read_voxel_map`, prepared
sparsely and planned by :class:`~planner_core.anytime.VolumePlanner`), or on a service
through :mod:`planner_client` with ``--server``; either way it checks its inputs as the
service does, shows a progress line per refinement on stderr and prints the last
refinement as a plan on stdout, in the schema of ``POST /maps/{id}/plan``. ``inspect`` says
what was read from a map file and what preparing it costs; of a 3-D voxel map
(:func:`mapio.read_voxel_map`), how much of its box is structure, and what preparing
it sparsely (:mod:`planner_core.sparse`) costs.

Exit statuses: 0 done, 2 bad arguments or input (one line on stderr, the
parser's message or the problem's detail), 1 any other failure.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import httpx
import numpy as np
from pydantic import ValidationError

import planner_client
from app import answers
from app.cli.arguments import FORMATS
from app.cli.drawing import plan_png
from app.errors import InputError, field_errors, validation_detail
from app.inputs import MapGeometry, cost_parameters, path_shape, planning_problem
from app.schemas import PathShape, StreamRequest
from app.worker.maps import cost_table
from mapio import (
    DEFAULT_MAX_BLOCKS,
    DEFAULT_MAX_VOXELS,
    LoadedMap,
    MapFileError,
    VoxelFrame,
    VoxelMap,
    WorldFrame,
    is_voxel_map,
    read_map,
    read_voxel_map,
)
from planner_core import (
    AnytimePlanner,
    CostParameters,
    PlanningProblem,
    Termination,
    prepare_map,
)
from planner_core.anytime import Refinement, VolumePlanner
from planner_core.sparse import SparseCosts, SparseMap, prepare_sparse, sparse_costs

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "CommandError", "run"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2

HISTOGRAM_EDGES = np.linspace(0.0, 1.0, 11)
"""Bins of ``inspect``'s occupancy histogram, each closed on the left as numpy's are; p = 0
and p = 1 have bins of their own."""


class CommandError(Exception):
    """A failure reported in one line, with the exit status it ends the command with."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


def run(args: argparse.Namespace) -> int:
    """Run the command of ``args`` (from :func:`app.cli.arguments.add_commands`); its exit
    status."""
    try:
        COMMANDS[args.command](args)
        sys.stdout.flush()
    except CommandError as exc:
        print(f"qtree-planner {args.command}: error: {exc}", file=sys.stderr)
        return exc.status
    except BrokenPipeError:
        # The reader has gone (`| head`): stop without a traceback, as shell tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    return EXIT_OK


# ------------------------------------------------------------------------ map files


def _read_bytes(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise CommandError(
            f"cannot read {what} {str(path)!r}: {exc.strerror}", EXIT_BAD_INPUT
        ) from None


def _read_map(args: argparse.Namespace, data: bytes) -> LoadedMap:
    yaml_text = None if args.yaml is None else _read_bytes(args.yaml, "--yaml")
    try:
        return read_map(data, yaml_text)
    except MapFileError as exc:
        raise CommandError(f"{exc.field}: {exc.reason}", EXIT_BAD_INPUT) from None


def _no_yaml(args: argparse.Namespace) -> None:
    """Refuse ``--yaml`` for a voxel map."""
    if args.yaml is not None:
        raise CommandError(
            "--yaml: a voxel map has no YAML (its frame is in the file)", EXIT_BAD_INPUT
        )


def _read_voxels(data: bytes) -> VoxelMap:
    """A voxel map file's bytes read (:func:`mapio.read_voxel_map`, the default limits)."""
    try:
        return read_voxel_map(data, max_voxels=DEFAULT_MAX_VOXELS, max_blocks=DEFAULT_MAX_BLOCKS)
    except MapFileError as exc:
        raise CommandError(f"{exc.field}: {exc.reason}", EXIT_BAD_INPUT) from None


# ----------------------------------------------------------------------------- plan


class ProgressLine:
    """A line per refinement on ``out``; on a terminal, one line rewritten in place."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.live = out.isatty()
        self.shown = False

    def refinement(
        self, seq: int, cost: float, feasible: bool, optimal: bool, vertices: int, ms: float
    ) -> None:
        state = "optimal" if optimal else "feasible" if feasible else "infeasible"
        line = f"refinement {seq}: cost {cost:.6g} ({state}), {vertices} vertices, {ms:.1f} ms"
        self.out.write(f"\r\x1b[K{line}" if self.live else f"{line}\n")
        self.out.flush()
        self.shown = True

    def done(self, reason: str, refinements: int, ms: float) -> None:
        line = f"done: {reason} after {refinements} refinements, {ms:.1f} ms"
        self.out.write(("\n" if self.live and self.shown else "") + line + "\n")
        self.out.flush()


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """What ``plan`` prints and draws."""

    plan: dict[str, Any]
    occupancy: np.ndarray | None
    path: np.ndarray
    start: tuple[int, ...]
    goal: tuple[int, ...]
    leaves: np.ndarray | None


def run_plan(args: argparse.Namespace) -> None:
    """``qtree-planner plan``."""
    progress = ProgressLine(sys.stderr)
    data = _read_bytes(args.map, "MAP")
    voxels = is_voxel_map(data)
    if voxels:
        _no_yaml(args)
        if args.out is not None:
            raise CommandError(
                "--out: a 3-D voxel map's plan is not drawn (the picture is of 2-D maps); "
                "leave --out out",
                EXIT_BAD_INPUT,
            )
    if args.server:
        result = _plan_on_server(args, data, progress)
    elif voxels:
        result = _plan_voxels_here(args, data, progress)
    else:
        result = _plan_here(args, data, progress)
    if args.out is not None:
        assert result.occupancy is not None
        picture = plan_png(result.occupancy, result.path, result.start, result.goal, result.leaves)
        try:
            args.out.write_bytes(picture)
        except OSError as exc:
            raise CommandError(
                f"cannot write {str(args.out)!r}: {exc.strerror}", EXIT_FAILED
            ) from None
    print(json.dumps(result.plan))
    infeasible = result.plan.get("infeasible")
    if infeasible is not None:
        # The least-obstacle path is printed; no feasible one exists, which is a failure.
        raise CommandError(f"no feasible path: {infeasible['detail']}", EXIT_FAILED)


def _no_path(args: argparse.Namespace) -> CommandError:
    return CommandError(
        f"no path within the deadline of {args.deadline:g} s; give a longer --deadline",
        EXIT_FAILED,
    )


def _point(cell: tuple[int, ...] | None, xy: tuple[float, ...] | None) -> Any:
    """A start or goal as the API's JSON: ``[row, col]`` (a voxel's ``[x, y, z]``) or
    ``{"x": .., "y": ..}`` (and ``"z"``)."""
    return list(cell) if xy is None else dict(zip("xyz", xy, strict=False))


def _stream_request(args: argparse.Namespace) -> StreamRequest:
    """The arguments as the body of ``POST /maps/{id}/plan/stream``, checked as the service
    checks it (so the errors read the same)."""
    values = {name: getattr(args, name) for name in ("epsilon", "lambda1", "lambda2", "deadline")}
    body = {
        "start": _point(args.start, args.start_xy),
        "goal": _point(args.goal, args.goal_xy),
        **{name: value for name, value in values.items() if value is not None},
    }
    try:
        return StreamRequest.model_validate(body)
    except ValidationError as exc:
        detail = validation_detail(field_errors(exc.errors(), "body"))
        raise CommandError(detail, EXIT_BAD_INPUT) from None


def _checked_inputs(
    args: argparse.Namespace, geometry: MapGeometry
) -> tuple[StreamRequest, PathShape, CostParameters, PlanningProblem]:
    """The request, the paths' shape, the cost parameters and the problem, checked against
    the map as the service checks them (the same errors)."""
    request = _stream_request(args)
    try:
        shape = path_shape(geometry, FORMATS[args.format], args.waypoints)
        params = cost_parameters(request.epsilon, request.lambda1, request.lambda2, "body")
        problem = planning_problem(geometry, request.start, request.goal, params, "body")
    except InputError as exc:
        raise CommandError(validation_detail(exc.errors), EXIT_BAD_INPUT) from None
    return request, shape, params, problem


def _deadline(request: StreamRequest) -> tuple[float, float | None]:
    """When planning begins (``time.monotonic``), and when its deadline is, if it has one."""
    began = time.monotonic()
    return began, None if request.deadline is None else began + request.deadline


def _run(
    planner: AnytimePlanner | VolumePlanner,
    began: float,
    deadline: float | None,
    args: argparse.Namespace,
    progress: ProgressLine,
) -> Refinement:
    """The planner's refinements to its end, a progress line each; the last one."""
    last = None
    count = 0
    for step in planner.steps(Termination(deadline=deadline)):
        if step is None:
            continue
        last = step
        count += 1
        path = last.path
        progress.refinement(
            count, path.cost, path.feasible, last.optimal, last.vertices, last.elapsed * 1000
        )
    progress.done(str(planner.stop_reason), count, (time.monotonic() - began) * 1000)
    if last is None:
        raise _no_path(args)
    return last


def _plan_here(args: argparse.Namespace, data: bytes, progress: ProgressLine) -> PlanResult:
    loaded = _read_map(args, data)
    height, width = loaded.occupancy.shape
    geometry = MapGeometry(args.map.name, loaded.source_format, height, width, loaded.frame)
    request, shape, params, problem = _checked_inputs(args, geometry)
    pmap = prepare_map(loaded.occupancy)  # after the checks: a bad point is told at once
    began, deadline = _deadline(request)
    planner = AnytimePlanner(pmap, problem, costs=cost_table(pmap, params))
    last = _run(planner, began, deadline, args, progress)
    return PlanResult(
        plan=json.loads(answers.plan_json(last, loaded.frame, 1, shape)),
        occupancy=loaded.occupancy,
        path=last.path.blocks,
        start=problem.start,
        goal=problem.goal,
        leaves=np.stack(pmap.blocks(last.leaves), axis=1),
    )


def _plan_voxels_here(args: argparse.Namespace, data: bytes, progress: ProgressLine) -> PlanResult:
    """``plan`` on a voxel map in this process, as a planner process plans on one (its
    blocks prepared sparsely, the anytime loop in 3-D)."""
    voxels = _read_voxels(data)
    x, y, z = voxels.shape
    geometry = MapGeometry(args.map.name, voxels.source_format, x, y, voxels.frame, z)
    request, shape, params, problem = _checked_inputs(args, geometry)
    prepared = prepare_sparse(voxels.blocks, voxels.probabilities, voxels.default, voxels.shape)
    began, deadline = _deadline(request)
    costs = sparse_costs(prepared.forest, params)
    forest, thresholds = prepared.forest, prepared.thresholds
    planner = VolumePlanner(forest, thresholds, costs, problem.start, problem.goal)
    last = _run(planner, began, deadline, args, progress)
    return PlanResult(
        plan=json.loads(answers.plan_json(last, voxels.frame, 1, shape)),
        occupancy=None,
        path=last.path.blocks,
        start=problem.start,
        goal=problem.goal,
        leaves=None,
    )


def _plan_on_server(args: argparse.Namespace, data: bytes, progress: ProgressLine) -> PlanResult:
    yaml_text = None if args.yaml is None else _read_bytes(args.yaml, "--yaml")
    try:
        with planner_client.Client(args.server) as client:
            info = client.upload_map(data, yaml=yaml_text, name=args.map.name)
            try:
                last = _stream(client, info.id, args, progress)
            finally:
                _forget(client, info.id)
    except planner_client.ApiError as exc:
        status = EXIT_BAD_INPUT if 400 <= exc.status < 500 else EXIT_FAILED
        raise CommandError(exc.detail, status) from None
    except httpx.HTTPError as exc:
        raise CommandError(f"cannot plan on {args.server}: {exc!r}", EXIT_FAILED) from None
    plan = planner_client.Plan(
        **{f.name: getattr(last, f.name) for f in dataclasses.fields(planner_client.Plan)}
    )
    frame = _frame(info)
    return PlanResult(
        plan=dataclasses.asdict(plan),
        occupancy=read_map(data, yaml_text).occupancy if args.out is not None else None,
        path=_path_blocks(last, frame),
        start=_cell(args.start, args.start_xy, frame),
        goal=_cell(args.goal, args.goal_xy, frame),
        leaves=None,
    )


def _stream(
    client: planner_client.Client, map_id: str, args: argparse.Namespace, progress: ProgressLine
) -> planner_client.Refinement:
    last = None
    for event in client.stream(
        map_id,
        _point(args.start, args.start_xy),
        _point(args.goal, args.goal_xy),
        args.deadline,
        epsilon=args.epsilon,
        lambda1=args.lambda1,
        lambda2=args.lambda2,
        format=FORMATS[args.format],  # type: ignore[arg-type]
        waypoints=args.waypoints,
    ):
        if isinstance(event, planner_client.Refinement):
            last = event
            progress.refinement(
                event.seq,
                event.cost,
                event.feasible,
                event.optimal,
                event.vertices,
                event.elapsed_ms,
            )
        else:
            progress.done(event.reason, event.refinements, event.elapsed_ms)
    if last is None:
        raise _no_path(args)
    return last


def _forget(client: planner_client.Client, map_id: str) -> None:
    """Delete the uploaded map; a failure only warns (a service forgets maps on restart)."""
    try:
        client.delete_map(map_id)
    except (planner_client.ApiError, httpx.HTTPError) as exc:
        print(f"qtree-planner plan: warning: map {map_id} not deleted: {exc!r}", file=sys.stderr)


def _frame(info: planner_client.MapInfo) -> WorldFrame | VoxelFrame | None:
    """The world frame of a map the service describes, or None."""
    if info.resolution is None or info.origin is None:
        return None
    if info.depth is not None:
        return VoxelFrame(info.resolution, info.origin, (info.height, info.width, info.depth))
    return WorldFrame(info.resolution, info.origin, info.height, info.width)


def _cell(
    cell: tuple[int, ...] | None,
    xy: tuple[float, ...] | None,
    frame: WorldFrame | VoxelFrame | None,
) -> tuple[int, ...]:
    """The cell (a voxel map's voxel) of a start or goal the service accepted (so a point in
    metres has one)."""
    if xy is None:
        assert cell is not None
        return cell
    assert frame is not None
    held = frame.to_voxel(*xy) if isinstance(frame, VoxelFrame) else frame.to_cell(*xy)
    assert held is not None
    return held


def _path_blocks(
    refinement: planner_client.Refinement, frame: WorldFrame | VoxelFrame | None
) -> np.ndarray:
    """The path's blocks ``(row, col, size)``, on a voxel map ``(x, y, z, size)``; for a
    nav_msgs/Path, the cells (voxels) of its poses, of size 1."""
    path = refinement.path
    if isinstance(path, planner_client.NavPath):
        assert frame is not None
        positions = [pose.pose.position for pose in path.poses]
        if isinstance(frame, VoxelFrame):
            cells = [frame.to_voxel(p.x, p.y, p.z) for p in positions]
        else:
            cells = [frame.to_cell(p.x, p.y) for p in positions]
        return np.array([(*cell, 1) for cell in cells if cell is not None], dtype=np.int64)
    rows = [
        (*b.voxel, b.size) if isinstance(b, planner_client.VoxelBlock) else (b.row, b.col, b.size)
        for b in path
    ]
    return np.array(rows, dtype=np.int64)


# -------------------------------------------------------------------------- inspect


def _size(nbytes: int) -> str:
    return f"{nbytes / 2**20:.1f} MiB" if nbytes >= 2**20 else f"{nbytes / 2**10:.1f} KiB"


def _histogram(values: np.ndarray, counts: np.ndarray | None = None) -> list[tuple[str, int]]:
    """``(bin, cells)``: p = 0, ten bins of width 0.1 (0 and 1 apart), p = 1; each value
    counted once, or ``counts`` times (a voxel map's blocks)."""
    values = np.ravel(values)
    weights = np.ones(len(values), dtype=np.int64) if counts is None else counts
    # Bin 0 is p = 0, bins 1-10 the tenths (closed on the left, as numpy's), bin 11 p = 1.
    tenth = np.clip(np.searchsorted(HISTOGRAM_EDGES, values, side="right"), 1, 10)
    which = np.where(values == 0.0, 0, np.where(values == 1.0, 11, tenth))
    totals = np.zeros(12, dtype=np.int64)
    np.add.at(totals, which, weights)  # exact integers, even for 2^60 voxels
    edges = itertools.pairwise(HISTOGRAM_EDGES)
    labels = [f"{low:.1f} {'<' if low == 0.0 else '<='} p < {high:.1f}" for low, high in edges]
    return list(zip(["p = 0", *labels, "p = 1"], totals.tolist(), strict=True))


def _histogram_lines(values: np.ndarray, counts: np.ndarray | None, total: int) -> list[str]:
    return ["occupancy:"] + [
        f"  {label:<16} {count:>10}  {100.0 * count / total:5.1f} %"
        for label, count in _histogram(values, counts)
    ]


def _frame_line(frame: WorldFrame | VoxelFrame | None, unit: str) -> str:
    """``inspect``'s frame line: metres per cell (or voxel), the origin, each axis's range."""
    if frame is None:
        return f"frame:      none ({unit}s only; no points in metres)"
    extent = frame.extent  # (low, high) per axis, x first
    ranges = zip("xyz", extent[::2], extent[1::2], strict=False)  # a 2-D frame: x and y
    return (
        f"frame:      {frame.resolution:g} m per {unit}, "
        f"origin ({', '.join(f'{value:g}' for value in frame.origin)}), "
        + ", ".join(f"{axis} in [{low:g}, {high:g}) m" for axis, low, high in ranges)
    )


def run_inspect(args: argparse.Namespace) -> None:
    """``qtree-planner inspect``."""
    data = _read_bytes(args.map, "MAP")
    if is_voxel_map(data):
        _no_yaml(args)
        _inspect_voxels(args, _read_voxels(data))
        return
    loaded = _read_map(args, data)
    occupancy = loaded.occupancy
    height, width = occupancy.shape
    # Compile the kernels on a tiny map first, so the time below is the map's own.
    prepare_map(np.zeros((2, 2))).block_costs(CostParameters())
    began = time.perf_counter()
    pmap = prepare_map(occupancy)
    prepared = time.perf_counter() - began
    costs = pmap.block_costs(CostParameters())
    costed = time.perf_counter() - began - prepared
    lines = [
        f"map:        {args.map}" + ("" if args.yaml is None else f" with {args.yaml}"),
        f"format:     {loaded.source_format}",
        f"size:       {height} x {width} cells ({height * width})",
    ]
    frame = loaded.frame
    lines.append(_frame_line(frame, "cell"))
    if frame is not None and not frame.converts_points:
        lines.append("            (yaw is not 0: points in metres are refused)")
    lines += _histogram_lines(occupancy, None, occupancy.size)
    side = pmap.tile_side
    lines += [
        f"quadtree:   {pmap.levels} levels; {pmap.tile_rows} x {pmap.tile_cols} tiles of "
        f"{side} x {side} cells ({pmap.tile_rows * side} x {pmap.tile_cols * side} with padding)",
        f"prepare:    {prepared:.3f} s, {_size(pmap.nbytes)} (information tables, thresholds, "
        "uniform blocks)",
        f"cost table: {costed:.3f} s, {_size(costs.nbytes)} per (epsilon, lambda1, lambda2)",
    ]
    print("\n".join(lines))


OCTREE_TILE_SIDES = (16, 32, 64)
"""The tile sides ``inspect`` reports for a voxel map: how much of it needs its voxels."""


def _sides(sides: np.ndarray) -> str:
    low, high = int(sides.min()), int(sides.max())
    return f", side {low}" if low == high else f", sides {low} to {high}"


def _inspect_voxels(args: argparse.Namespace, voxels: VoxelMap) -> None:
    """``inspect`` of a 3-D voxel map: what was read and how much of its box is structure."""
    total = voxels.total_voxels
    volumes = voxels.block_volumes()
    outside = total - int(volumes.sum())
    lines = [
        f"map:        {args.map}",
        f"format:     {voxels.source_format}",
        f"size:       {' x '.join(map(str, voxels.shape))} voxels ({total})",
    ]
    lines.append(_frame_line(voxels.frame, "voxel"))
    values = np.append(voxels.probabilities, voxels.default)
    lines += _histogram_lines(values, np.append(volumes, outside), total)
    held = voxels.blocks.nbytes + voxels.probabilities.nbytes
    sides = 1 << voxels.blocks[:, 3]
    lines.append(
        f"blocks:     {len(voxels.blocks)} cubes of one probability"
        + (_sides(sides) if len(sides) else "")
        + f"; p = {voxels.default:g} in the other {outside} voxels; "
        f"{_size(held)}, {held / total:.3g} bytes per voxel of the box"
    )
    tiles = []
    for side in OCTREE_TILE_SIDES:
        mixed, count = voxels.mixed_tiles(side.bit_length() - 1)
        tiles.append(f"{side}^3 {mixed} of {count} ({100.0 * mixed / count:.1f} %)")
    # Compile the kernels on a tiny map first, so the times below are the map's own.
    _prepare_voxels(np.zeros((0, 4), dtype=np.int64), np.zeros(0), 0.0, (2, 2, 2))
    began = time.perf_counter()
    prepared, costs = _prepare_voxels(
        voxels.blocks, voxels.probabilities, voxels.default, voxels.shape
    )
    sparse = prepared.forest
    seconds = time.perf_counter() - began
    mixed_nodes = int(np.isnan(sparse.value).sum())
    feasibility = costs.feasibility
    components = int(feasibility.component.max(initial=0))
    points = "voxels --start X,Y,Z --goal X,Y,Z"
    if voxels.frame is not None:
        points += " or metres --start-xy=X,Y,Z --goal-xy=X,Y,Z"
    lines += [
        "octree:     tiles holding more than one value: " + ", ".join(tiles),
        f"prepare:    {seconds:.3f} s, {_size(prepared.nbytes)} "
        f"({sparse.nodes.size} nodes: the blocks and their ancestors, {mixed_nodes} mixed), "
        f"cost table {_size(costs.nbytes)} ({feasibility.leaves.size} epsilon-pure blocks, "
        f"{components} free component{'' if components == 1 else 's'})",
        f"plan:       qtree-planner plan, here or on a service (--server), with {points}; "
        "in Python, planner_core.anytime.VolumePlanner",
    ]
    print("\n".join(lines))


def _prepare_voxels(
    blocks: np.ndarray, values: np.ndarray, default: float, shape: tuple[int, ...]
) -> tuple[SparseMap, SparseCosts]:
    prepared = prepare_sparse(blocks, values, default, shape)
    return prepared, sparse_costs(prepared.forest, CostParameters())


COMMANDS: dict[str, Callable[[argparse.Namespace], None]] = {
    "plan": run_plan,
    "inspect": run_inspect,
}
"""What each command of :func:`app.cli.arguments.add_commands` runs."""
