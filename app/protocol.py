"""The messages between the web process and its planner processes.

The web process (:class:`app.web.pool.PlannerPool`) and each planner process
(:func:`app.worker.loop.serve`) share a pipe; everything on it is one of the
frozen dataclasses below, pickled. This module is all that the two sides
share of each other.

Web -> worker: :class:`Start` a job (one of :data:`Job`), :class:`Cancel` it,
:class:`Forget` a map (deleted or evicted: unmap it), :class:`Patched`: a map
has a new version (apply it now, before a job asks for it), :class:`Written`:
a version is in the prepared files whole (map it from there).

A stored map is planned on at a version (:class:`MapVersion`): version 1 is
the grid as uploaded, prepared once per content key; each later version is
the one before with a :class:`GridPatch` applied, read by the worker from the
prepared files (:meth:`app.prepared.PreparedFiles.patches`), or, once its
patches have gone quiet, that version written whole (:class:`WriteVersionJob`).

Worker -> web: :class:`Ready` once warm, then :class:`Reply` per item of a
job, in order: a stream sends :class:`Refined` per refinement, then
:class:`Ended`; a one-step job sends :class:`Answer`; a job that fails sends
:class:`Invalid`, :class:`TooManyLeaves`, :class:`OverTime` or
:class:`Failed`. The pool itself gives the jobs of a process that died a
:class:`Died`. After a final item (:func:`is_final`) a job holds no slot.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np

from app.schemas import PathShape
from mapio import WorldFrame
from planner_core import CostParameters, PlanningProblem

__all__ = [
    "AbstractionJob",
    "Answer",
    "Cancel",
    "Died",
    "Ended",
    "Failed",
    "Forget",
    "GridPatch",
    "ImageJob",
    "Invalid",
    "Item",
    "Job",
    "MapVersion",
    "Optimum",
    "OverTime",
    "Patched",
    "PlanJob",
    "PrepareJob",
    "Ready",
    "Refined",
    "Reply",
    "Start",
    "StreamJob",
    "TooManyLeaves",
    "WriteVersionJob",
    "Written",
    "is_final",
]


# ------------------------------------------------------------------------- maps


@dataclass(frozen=True)
class MapVersion:
    """A stored map at a version: its grid's content key at upload (version 1, whose
    prepared files are shared by every map of that content), its id (whose patches make the
    later versions) and the version."""

    key: str
    map_id: str
    version: int = 1
    volume: bool = False
    """A 3-D voxel map (:meth:`app.prepared.PreparedFiles.voxels_path`), which has no
    later versions."""


@dataclass(frozen=True, eq=False)
class GridPatch:
    """New values for a rectangle of cells: what makes a map's ``version`` from the one before.

    ``values`` is float64, shape (height, width), read-only; ``(top, left)`` its first cell;
    a NaN keeps the cell as it was (:meth:`values_over`).
    """

    version: int
    top: int
    left: int
    values: np.ndarray

    @property
    def box(self) -> tuple[int, int, int, int]:
        """The cells it changes: ``(top, left, bottom, right)``, half-open."""
        height, width = self.values.shape
        return (self.top, self.left, self.top + height, self.left + width)

    @property
    def nbytes(self) -> int:
        return int(self.values.nbytes)

    def values_over(self, grid: np.ndarray) -> np.ndarray:
        """The rectangle's values on ``grid`` (the version before): a NaN keeps the cell's
        value there (a JSON ``null`` in the patch)."""
        height, width = self.values.shape
        before = grid[self.top : self.top + height, self.left : self.left + width]
        return np.where(np.isnan(self.values), before, self.values)

    def apply(self, grid: np.ndarray) -> None:
        """Write the values into ``grid`` (the version before), in place."""
        height, width = self.values.shape
        grid[self.top : self.top + height, self.left : self.left + width] = self.values_over(grid)

    def to_bytes(self) -> bytes:
        """The patch as ``.npz`` bytes (its values and ``[version, top, left]``)."""
        buffer = io.BytesIO()
        where = np.array([self.version, self.top, self.left], dtype=np.int64)
        np.savez(buffer, values=self.values, where=where)
        return buffer.getvalue()

    @staticmethod
    def from_bytes(data: bytes) -> GridPatch:
        with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
            version, top, left = (int(v) for v in arrays["where"])
            values = np.ascontiguousarray(arrays["values"], dtype=np.float64)
        values.setflags(write=False)
        return GridPatch(version, top, left, values)


# ------------------------------------------------------------------------- jobs


@dataclass(frozen=True)
class PrepareJob:
    """Prepare a map from its grid file: tables, thresholds, and the default cost table.
    Answered with the bytes of its prepared files. A voxel map (``volume``) is prepared
    in the process's memory from its blocks (:meth:`app.prepared.PreparedFiles.voxels_path`)."""

    key: str
    volume: bool = False


@dataclass(frozen=True)
class _OnMap:
    """A job on a map at a version."""

    map: MapVersion

    @property
    def key(self) -> str:
        """The content key of the map's prepared files."""
        return self.map.key


@dataclass(frozen=True)
class PlanJob(_OnMap):
    """One plan on T_beta (T_W for ``beta=None``); answered with a Plan's JSON, its path in
    ``shape``, planned on ``map`` or a later version."""

    problem: PlanningProblem
    beta: float | None
    frame: WorldFrame | None
    shape: PathShape = field(default_factory=PathShape)


@dataclass(frozen=True, eq=False)
class Optimum:
    """A stream's T_W optimum on version ``version``: its path's blocks, ``(row, col,
    size)`` per row (int64)."""

    version: int
    blocks: np.ndarray


@dataclass(frozen=True)
class StreamJob(_OnMap):
    """The anytime stream: a StreamRefinement's JSON per refinement, then how it ended.

    ``began`` is the stream's ``time.monotonic()`` start in the web process
    (the clock is the system's, shared by processes), ``deadline`` an instant
    on the same clock, ``resume_after`` the refinements not to send again;
    with ``tree_changes`` each refinement says how its tree's leaves changed;
    ``shape`` is how its paths are sent. ``settled_on``: the optimum a follow-mode
    stream settled on at an earlier version; when it still holds
    (:func:`planner_core.replanning.optimum_holds`) the job sends no refinement and
    ends ``optimal`` with ``kept``; otherwise, when its path is still feasible, it is
    the first refinement (the planner's incumbent), and the optimum the second.
    ``resumed_seed``: the job resumes a run that began so, from that version's optimum,
    which it does not have: of its own run it sends only the optimum, as refinement 2.
    """

    problem: PlanningProblem
    frame: WorldFrame | None
    began: float
    deadline: float | None
    resume_after: int
    tree_changes: bool = False
    shape: PathShape = field(default_factory=PathShape)
    settled_on: Optimum | None = None
    resumed_seed: int | None = None


@dataclass(frozen=True)
class ImageJob(_OnMap):
    """The map's grid as a grey PNG, written once per version next to its prepared files;
    answered with the file's path. On a voxel map, the slice at ``z``."""

    z: int | None = None


@dataclass(frozen=True)
class AbstractionJob(_OnMap):
    """The leaves of T_beta with their costs; answered with an Abstraction's JSON (objects
    or columns)."""

    beta: float | None
    params: CostParameters
    max_leaves: int
    region: tuple[int, int, int, int] | None = None
    columns: bool = False


@dataclass(frozen=True)
class WriteVersionJob(_OnMap):
    """Write the map's latest version (``map.version`` or later) whole into the prepared
    files, and map it from there; answered with the version (1: nothing to write; 0: a patch
    overtook the write, which left nothing). The planner process runs it when no other job
    waits, a step per array."""


Job = PrepareJob | PlanJob | StreamJob | AbstractionJob | ImageJob | WriteVersionJob


# --------------------------------------------------------------- web -> worker


@dataclass(frozen=True)
class Start:
    job_id: int
    job: Job


@dataclass(frozen=True)
class Cancel:
    job_id: int


@dataclass(frozen=True)
class Forget:
    """Unmap the maps of a content key (deleted, or its files evicted) or the later versions
    of one map (deleted)."""

    key: str
    map_id: str | None = None


@dataclass(frozen=True)
class Patched:
    """Map ``map.map_id`` has version ``map.version`` now."""

    map: MapVersion


@dataclass(frozen=True)
class Written:
    """Version ``map.version`` of map ``map.map_id`` is in the prepared files whole: a
    process at that version maps it from there, in place of its own pages of it."""

    map: MapVersion


# -------------------------------------------------------------- worker -> web


@dataclass(frozen=True)
class Ready:
    """The process has warmed up and takes jobs; ``compiled``: the kernels numba compiled
    for it (0 where the cache had them all)."""

    compiled: int


@dataclass(frozen=True)
class Refined:
    """A stream's refinement: its sequence number, the map version it was planned on, and
    its event's JSON."""

    seq: int
    version: int
    data: bytes
    seed: int | None = None
    """The version whose optimum the job began from (its first refinement, the planner's
    incumbent), if it did; the event's id names it, for a resume
    (:attr:`StreamJob.resumed_seed`)."""


@dataclass(frozen=True)
class Ended:
    """A stream ended, after refinement ``last_seq``: why (the planner's stop reason, such
    as ``optimal``, ``infeasible`` or ``deadline``; or ``time_limit``). ``optimum``: the
    feasible T_W optimum it ended on, if any; ``kept``: that optimum is the job's
    ``settled_on``, still the optimum, and no refinement was sent."""

    reason: str
    last_seq: int
    optimum: Optimum | None = None
    kept: bool = False


@dataclass(frozen=True)
class Answer:
    """A one-step job's answer (what the job's docstring says)."""

    payload: bytes | int | str


@dataclass(frozen=True)
class Invalid:
    """An input planner_core or mapio refused: its field and why."""

    field: str
    reason: str


@dataclass(frozen=True)
class TooManyLeaves:
    """An abstraction with more leaves than the service sends."""

    leaves: int
    limit: int


@dataclass(frozen=True)
class OverTime:
    """A plan used the planner time a job may take before it found its path."""

    seconds: float


@dataclass(frozen=True)
class Failed:
    """A bug: the worker logged it; ``message`` is its first line."""

    message: str


@dataclass(frozen=True)
class Died:
    """The job's planner process died (made by the pool, not sent)."""

    exitcode: int | None


Item = Refined | Ended | Answer | Invalid | TooManyLeaves | OverTime | Failed | Died


@dataclass(frozen=True)
class Reply:
    """An item of job ``job_id``."""

    job_id: int
    item: Item


def is_final(item: Item) -> bool:
    """Whether ``item`` is a job's last (every kind but a stream's refinement)."""
    return not isinstance(item, Refined)
