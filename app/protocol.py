"""The messages between the web process and its planner processes.

The web process (:class:`app.web.pool.PlannerPool`) and each planner process
(:func:`app.worker.loop.serve`) share a pipe; everything on it is one of the
frozen dataclasses below, pickled. This module is all that the two sides
share of each other.

Web -> worker: :class:`Start` a job (one of :data:`Job`), :class:`Cancel` it,
:class:`Forget` a map (deleted or evicted: unmap it).

Worker -> web: :class:`Ready` once warm, then :class:`Reply` per item of a
job, in order: a stream sends :class:`Refined` per refinement, then
:class:`Ended`; a one-step job sends :class:`Answer`; a job that fails sends
:class:`Invalid`, :class:`TooManyLeaves`, :class:`OverTime` or
:class:`Failed`. The pool itself gives the jobs of a process that died a
:class:`Died`. After a final item (:func:`is_final`) a job holds no slot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    "ImageJob",
    "Invalid",
    "Item",
    "Job",
    "OverTime",
    "PlanJob",
    "PrepareJob",
    "Ready",
    "Refined",
    "Reply",
    "Start",
    "StreamJob",
    "TooManyLeaves",
    "is_final",
]


# ------------------------------------------------------------------------- jobs


@dataclass(frozen=True)
class PrepareJob:
    """Prepare a map from its grid file: tables, thresholds, and the default cost table.
    Answered with the bytes of its prepared files."""

    key: str


@dataclass(frozen=True)
class PlanJob:
    """One plan on T_beta (T_W for ``beta=None``); answered with a Plan's JSON, its path in
    ``shape``."""

    key: str
    problem: PlanningProblem
    beta: float | None
    frame: WorldFrame | None
    shape: PathShape = field(default_factory=PathShape)


@dataclass(frozen=True)
class StreamJob:
    """The anytime stream: a StreamRefinement's JSON per refinement, then how it ended.

    ``began`` is the stream's ``time.monotonic()`` start in the web process
    (the clock is the system's, shared by processes), ``deadline`` an instant
    on the same clock, ``resume_after`` the refinements not to send again;
    with ``tree_changes`` each refinement says how its tree's leaves changed;
    ``shape`` is how its paths are sent.
    """

    key: str
    problem: PlanningProblem
    frame: WorldFrame | None
    began: float
    deadline: float | None
    resume_after: int
    tree_changes: bool = False
    shape: PathShape = field(default_factory=PathShape)


@dataclass(frozen=True)
class ImageJob:
    """The map's grid as a grey PNG, written once next to its prepared files; answered with
    the file's path."""

    key: str


@dataclass(frozen=True)
class AbstractionJob:
    """The leaves of T_beta with their costs; answered with an Abstraction's JSON (objects
    or columns)."""

    key: str
    beta: float | None
    params: CostParameters
    max_leaves: int
    region: tuple[int, int, int, int] | None = None
    columns: bool = False


Job = PrepareJob | PlanJob | StreamJob | AbstractionJob | ImageJob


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
    key: str


# -------------------------------------------------------------- worker -> web


@dataclass(frozen=True)
class Ready:
    """The process has warmed up and takes jobs."""


@dataclass(frozen=True)
class Refined:
    """A stream's refinement: its sequence number and its event's JSON."""

    seq: int
    data: bytes


@dataclass(frozen=True)
class Ended:
    """A stream ended, after refinement ``last_seq``: why (the planner's stop reason, such
    as ``optimal``, ``infeasible`` or ``deadline``; or ``time_limit``)."""

    reason: str
    last_seq: int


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
