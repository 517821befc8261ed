"""What each job does in a planner process, a slice of work per step.

:func:`steps` turns a job (:data:`app.protocol.Job`) into a generator: each
``next()`` does one slice of planner work (a few milliseconds at most) and
yields None, or an item to send (:data:`app.protocol.Item`). The loop
(:mod:`app.worker.loop`) interleaves the generators of its jobs. Answers
are made here, JSON already, from the models of :mod:`app.answers`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from app import answers
from app.files import write_file
from app.protocol import (
    AbstractionJob,
    Answer,
    Ended,
    ImageJob,
    Item,
    Job,
    MapVersion,
    Optimum,
    PlanJob,
    PrepareJob,
    Refined,
    StreamJob,
    WriteVersionJob,
)
from app.worker.maps import LoadedMaps
from mapio.render import occupancy_png
from planner_core import AnytimePlanner, Termination, plan_steps
from planner_core.anytime import VolumePlanner, volume_tree_refinement
from planner_core.replanning import optimum_holds
from planner_core.sparse import SparseCosts, SparseForest, SparseMap

__all__ = ["JobState", "PlanOverTimeError", "TooManyLeavesError", "steps"]

log = logging.getLogger("qtree.worker")

Steps = Iterator[Item | None]

LEAF_SLICE = 4096
"""Leaves an abstraction's step makes into models (a few milliseconds)."""

SEEDED_OPTIMUM_SEQ = 2
"""A run that began from its incumbent sends it as refinement 1, then the optimum."""


@dataclass
class JobState:
    """What the loop tells a running job between its steps."""

    over_time: bool = False
    """The job used its planner time (``max_job_seconds``): stop, saying so."""


class PlanOverTimeError(Exception):
    """A plan job used its planner time before it found its path."""


class TooManyLeavesError(Exception):
    """An abstraction with more leaves than the service sends."""

    def __init__(self, leaves: int, limit: int) -> None:
        super().__init__(f"{leaves} leaves, over {limit}")
        self.leaves = leaves
        self.limit = limit


def steps(job: Job, maps: LoadedMaps, state: JobState) -> Steps:
    """The steps of ``job``; its failures are raised from ``next()``."""
    match job:
        case StreamJob(map=MapVersion(volume=True)):
            return _volume_stream(job, maps, state)
        case StreamJob():
            return _stream(job, maps, state)
        case PlanJob(map=MapVersion(volume=True)):
            return _volume_plan(job, maps, state)
        case PlanJob():
            return _plan(job, maps, state)
        case AbstractionJob():
            return _abstraction(job, maps)
        case ImageJob():
            return _image(job, maps)
        case PrepareJob():
            return _prepare(job, maps)
        case WriteVersionJob():
            return _write_version(job, maps)


def _ms(seconds: float) -> float:
    return round(seconds * 1000.0, 3)


def _stream(job: StreamJob, maps: LoadedMaps, state: JobState) -> Steps:
    """A stream on one version of its map: each refinement after the first ``resume_after``,
    then its end; or, when the optimum it settled on before still holds, only the end."""
    with maps.reading(job.map, job.problem.params) as (held, costs):
        settled = job.settled_on
        incumbent = None
        if settled is not None:
            changes = held.changes_since(settled.version)
            if changes is not None and optimum_holds(settled.blocks, changes):
                fields = {
                    "map": job.map.map_id,
                    "version": held.version,
                    "kept_from": settled.version,
                }
                log.debug("optimum kept", extra={"fields": fields})
                yield Ended("optimal", 0, Optimum(held.version, settled.blocks), kept=True)
                return
            incumbent = settled.blocks[:, :2]  # a T_W path: every block a cell
        pmap = held.pmap
        planner = AnytimePlanner(pmap, job.problem, costs=costs, incumbent=incumbent)
        seed = job.resumed_seed
        if planner.incumbent is not None:
            seed = settled.version
        termination = Termination(deadline=job.deadline, cancelled=lambda: state.over_time)
        seq = 0
        sent_leaves = np.empty(0, dtype=np.int64)  # the leaves of the last tree sent
        last = None
        for ref in planner.steps(termination):
            if ref is None:
                yield None  # a slice of work: other jobs may run now
                continue
            if job.resumed_seed is not None:
                # The run resumed sent its incumbent, then the optimum: this run's optimum.
                if not ref.optimal:
                    continue
                seq = SEEDED_OPTIMUM_SEQ
            else:
                seq += 1
            last = ref
            if seq <= job.resume_after:
                continue
            changes = None
            if job.tree_changes and ref.tree.kind != "T_W":
                changes = answers.tree_changes(pmap, costs, sent_leaves, ref.leaves)
                sent_leaves = np.empty(0, dtype=np.int64) if changes.omitted else ref.leaves
            data = answers.stream_refinement_json(
                ref,
                job.frame,
                held.version,
                seq,
                _ms(time.monotonic() - job.began),
                job.shape,
                changes,
                kept_from=seed if ref.incumbent else None,
            )
            yield Refined(seq, held.version, data, seed)
    reason = "time_limit" if state.over_time else str(planner.stop_reason)
    optimum = None
    if reason == "optimal" and last is not None and last.optimal and last.path.feasible:
        optimum = Optimum(held.version, last.path.blocks)
    yield Ended(reason, seq, optimum)


def _volume_of(job: StreamJob | PlanJob, maps: LoadedMaps) -> tuple[SparseMap, SparseCosts]:
    """A voxel map's prepared tables, and its cost table of the job's parameters."""
    return maps.volume(job.key), maps.volume_costs(job.key, job.problem.params)


def _volume_planner(
    job: StreamJob | PlanJob, prepared: SparseMap, costs: SparseCosts
) -> VolumePlanner:
    problem = job.problem
    return VolumePlanner(prepared.forest, prepared.thresholds, costs, problem.start, problem.goal)


def _volume_stream(job: StreamJob, maps: LoadedMaps, state: JobState) -> Steps:
    """A stream on a voxel map (version 1 always: voxel maps take no patches): each
    refinement after the first ``resume_after``, then its end."""
    prepared, costs = _volume_of(job, maps)
    planner = _volume_planner(job, prepared, costs)
    termination = Termination(deadline=job.deadline, cancelled=lambda: state.over_time)
    seq = 0
    sent_leaves = np.empty(0, dtype=np.int64)  # the leaves of the last tree sent
    for ref in planner.steps(termination):
        if ref is None:
            yield None
            continue
        seq += 1
        if seq <= job.resume_after:
            continue
        changes = None
        if job.tree_changes and ref.tree.kind != "T_W":
            changes = answers.tree_changes(prepared.forest, costs, sent_leaves, ref.leaves)
            sent_leaves = np.empty(0, dtype=np.int64) if changes.omitted else ref.leaves
        elapsed = _ms(time.monotonic() - job.began)
        data = answers.stream_refinement_json(ref, job.frame, 1, seq, elapsed, job.shape, changes)
        yield Refined(seq, 1, data)
    yield Ended("time_limit" if state.over_time else str(planner.stop_reason), seq)


def _volume_plan(job: PlanJob, maps: LoadedMaps, state: JobState) -> Steps:
    """One plan on a voxel map: on T_beta, or (``beta=None``) T_W's optimum."""
    prepared, costs = _volume_of(job, maps)
    problem = job.problem
    if job.beta is not None:
        ref = volume_tree_refinement(
            prepared.forest, prepared.thresholds, costs, problem.start, problem.goal, job.beta
        )
        yield Answer(answers.plan_json(ref, job.frame, 1, job.shape))
        return
    planner = _volume_planner(job, prepared, costs)
    last = None
    for ref in planner.steps(Termination(cancelled=lambda: state.over_time)):
        if ref is None:
            yield None
        else:
            last = ref
    if last is None or not last.optimal:
        raise PlanOverTimeError
    yield Answer(answers.plan_json(last, job.frame, 1, job.shape))


def _plan(job: PlanJob, maps: LoadedMaps, state: JobState) -> Steps:
    with maps.reading(job.map, job.problem.params) as (held, costs):
        for refinement in plan_steps(held.pmap, job.problem, beta=job.beta, costs=costs):
            if refinement is None:
                if state.over_time:
                    raise PlanOverTimeError
                yield None
                continue
            yield Answer(answers.plan_json(refinement, job.frame, held.version, job.shape))


def _abstraction(job: AbstractionJob, maps: LoadedMaps) -> Steps:
    with maps.reading(job.map, job.params) as (held, costs):
        pmap = held.pmap
        leaves = pmap.leaves(job.beta)
        vertices = int(leaves.size)
        if job.region is not None:
            rows, cols, sizes = pmap.blocks(leaves)
            top, left, bottom, right = job.region
            inside = (
                (rows <= bottom) & (rows + sizes > top) & (cols <= right) & (cols + sizes > left)
            )
            leaves = leaves[inside]
        if leaves.size > job.max_leaves:
            raise TooManyLeavesError(int(leaves.size), job.max_leaves)
        if job.columns:
            document = answers.abstraction_columns(pmap, costs, job.beta, leaves, vertices)
            yield Answer(document.model_dump_json().encode())
            return
        # A model per leaf: 2-8 us each, so in slices, between which other jobs run.
        objects = []
        for start in range(0, leaves.size, LEAF_SLICE):
            objects += answers.leaf_objects(pmap, costs, leaves[start : start + LEAF_SLICE])
            yield None
        document = answers.abstraction(pmap, job.beta, objects, vertices)
        yield Answer(document.model_dump_json().encode())


def _prepare(job: PrepareJob, maps: LoadedMaps) -> Steps:
    yield Answer(maps.prepare(job.key, job.volume))


def _write_version(job: WriteVersionJob, maps: LoadedMaps) -> Steps:
    version = yield from maps.write_version(job.map)
    yield Answer(0 if version is None else version)


def _voxel_slice(forest: SparseForest, z: int) -> np.ndarray:
    """p(occupied) of the voxels at height ``z``, as a grid: row x, column y."""
    X, Y, _ = forest.shape
    x, y = np.indices((X, Y)).reshape(2, -1)
    return forest.occupancy_at(np.column_stack([x, y, np.full(x.size, z)])).reshape(X, Y)


def _image(job: ImageJob, maps: LoadedMaps) -> Steps:
    if job.z is not None:
        path = maps.files.image_path(job.map.key, job.map.map_id, 1, job.z)
        if not path.exists():
            write_file(path, occupancy_png(_voxel_slice(maps.volume(job.key).forest, job.z)))
        yield Answer(str(path))
        return
    held = maps.at(job.map)
    path = maps.files.image_path(job.map.key, job.map.map_id, held.version)
    if not path.exists():
        write_file(path, occupancy_png(held.pmap.grid.occupancy))
    yield Answer(str(path))
