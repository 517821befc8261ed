"""How the planner shares its work between the trees before T_W and the T_W search.

The promise is a usable path soon and the optimum never much later than the
optimal search alone would give it. The two pull apart: every tree searched
before T_W is work the optimum waits for. So the planner races them. The
exact T_W search (:class:`planner_core.finest.FinestSearch`) runs from the
start, in slices; the abstract side (the trees of :mod:`planner_core.rules`,
searched, and the corridor search) may spend at most a share of the work the
T_W search has done so far (until the first feasible path, plus a small
allowance, :data:`TREES_AHEAD`). When the T_W search ends first, its path is
the optimum and the run ends: however the trees fare, the whole run costs at
most ``1 + share`` times the T_W search, plus the allowance and a run's fixed
cost.

Work is counted, not timed, so a run is deterministic and a stream can be
resumed by running it again: in units of one vertex settled by the T_W
search, the other kinds of work weighted by what they cost per item (the
weights below, measured on the benchmark maps; ``bench/anytime_bench.py``
prints them). The share is larger before the first feasible path, whose
arrival is what the trees are for, and small after it, when only the T_W
search can give the optimum. The T_W search also has a head start: problems
whose optimum is that cheap get it as their first refinement.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planner_core.numbering import aligned_cells

if TYPE_CHECKING:
    from planner_core.costs import BlockCosts
    from planner_core.graph import UniformBlocks

__all__ = [
    "CORRIDOR_SLICE",
    "CORRIDOR_WEIGHT",
    "DIRECT",
    "FINEST_SLICE",
    "HEAD_MIN",
    "HEAD_START",
    "PAINT_WEIGHT",
    "SEARCH_WEIGHT",
    "SHARE_AFTER",
    "SHARE_BEFORE",
    "STEP_WEIGHT",
    "TREES_AHEAD",
    "Budget",
    "SearchCosts",
    "Work",
    "corridor_pays",
    "head_start",
    "measure_searches",
]

FINEST_SLICE = 4096
"""Vertices the T_W search settles per slice, between termination checks (about a millisecond)."""

CORRIDOR_SLICE = 256
"""Blocks the corridor search visits in its first slice; each next slice doubles, up to
:data:`FINEST_SLICE`."""

HEAD_START = 16384
"""Vertices the T_W search settles alone on a problem expected to be direct (about 6 ms)."""

HEAD_MIN = 256
"""Vertices the T_W search settles alone on other problems."""

DIRECT = 4096
"""A problem whose T_W search is expected to settle at most this many vertices is direct:
its head start is :data:`HEAD_START`, so its first refinement is, most likely, the
optimum (:class:`SearchCosts`)."""

SHARE_BEFORE = 1.0
"""The trees' share of the T_W search's work until a path is feasible."""

SHARE_AFTER = 0.2
"""The trees' share of the T_W search's work once a path is feasible."""

TREES_AHEAD = 2048.0
"""Work the trees may spend ahead of their share until a path is feasible: the first tree
and the corridor's start (0.5-0.8 ms). The T_W search's work so far is not wasted, but a
stream's first refinement waits for it; in a burst of 16 streams per planner process it
took 40 % of their CPU to the first refinement."""

SEARCH_WEIGHT = 1.5
"""Work per vertex settled by an abstract search (:func:`planner_core.search.shortest_path`):
540-870 ns, against 340-490 ns per vertex of the T_W search."""

PAINT_WEIGHT = 0.5
"""Work per new leaf, made (:mod:`planner_core.qtree`) and painted (:func:`paint_leaves`):
70-220 ns."""

CORRIDOR_WEIGHT = 0.6
"""Work per block the corridor search visits (:class:`planner_core.corridor.CorridorSearch`):
210-460 ns on mazes and game maps, where corridors are long; its fixed cost (0.1-0.2 ms)
is a tree's (:data:`STEP_WEIGHT`)."""

STEP_WEIGHT = 400.0
"""Work of a tree's fixed cost, the Python around its making and its search: 0.1-0.2 ms."""


@dataclass(frozen=True)
class Work:
    """A request of the abstract side: at most this much work, next."""

    units: float


@dataclass
class Budget:
    """The work of both sides so far, and when the abstract side may spend more.

    Attributes
    ----------
    trees : float
        Work spent on the trees before T_W (and the corridor search).
    finest : int
        Vertices the T_W search has settled.
    """

    trees: float = 0.0
    finest: int = 0

    head_start: int = HEAD_MIN
    """Vertices the T_W search settles before the trees start (:func:`head_start`)."""

    def owed(self, units: float, feasible: bool) -> int:
        """Vertices the T_W search must settle before ``units`` more of the trees' work may run."""
        share, ahead = (SHARE_AFTER, 0.0) if feasible else (SHARE_BEFORE, TREES_AHEAD)
        need = math.ceil((self.trees + units - ahead) / share) - self.finest
        return max(need, self.head_start - self.finest, 0)

    def spend(self, units: float) -> None:
        """Count work done on the trees."""
        self.trees += units


def head_start(search_costs: SearchCosts | None, distance: int) -> int:
    """The T_W search's head start on a problem whose ends are ``distance`` apart (L1).

    :data:`HEAD_START` where the map's cost model expects the search to settle
    at most :data:`DIRECT` vertices, else :data:`HEAD_MIN` (and without a
    model).
    """
    if search_costs is not None and search_costs.rate * distance <= DIRECT:
        return HEAD_START
    return HEAD_MIN


def corridor_pays(search_costs: SearchCosts | None) -> bool:
    """Whether to try the corridor search: where it visits several times fewer vertices than the
    T_W search would (:data:`CORRIDOR_GAIN`), and without a model."""
    return search_costs is None or search_costs.corridor_gain >= CORRIDOR_GAIN


SAMPLES = 5
"""Far-apart pairs whose T_W searches measure a map's :attr:`SearchCosts.rate`."""

SAMPLE_CAP = 4 * DIRECT
"""The most vertices a measuring search settles: past it, the map is far from direct."""

CORRIDOR_GAIN = 3.0
"""The corridor search is tried only where the T_W search has this many vertices per free
epsilon-pure block or more: elsewhere (a maze of one-cell corridors) it costs what the
T_W search does."""


@dataclass(frozen=True)
class SearchCosts:
    """What a map's searches cost, measured once per cost table: the planner's cost model.

    Attributes
    ----------
    rate : float
        Vertices a T_W search settles per cell of L1 distance between its ends:
        the median over :data:`SAMPLES` far-apart pairs (each stopped at
        :data:`SAMPLE_CAP`). A pair whose ``rate * L1`` is within
        :data:`DIRECT` gets its optimum as its first refinement.
    corridor_gain : float
        Feasible rim cells (the T_W search's vertices) per free epsilon-pure
        block (the corridor search's): how much cheaper the corridor is.
    """

    rate: float
    corridor_gain: float

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"finest_rate": np.array(self.rate), "corridor_gain": np.array(self.corridor_gain)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> SearchCosts:
        return cls(float(arrays["finest_rate"]), float(arrays["corridor_gain"]))


def measure_searches(costs: BlockCosts, uniform: UniformBlocks) -> SearchCosts:
    """Measure a map's search costs (:class:`SearchCosts`) for one cost table.

    The sample pairs are drawn, with a fixed seed, from the largest free
    component, at L1 distance of at least half the map's longer side where
    it has such pairs: the same map always gets the same model.
    """
    from planner_core.finest import FinestSearch

    feasibility = costs.feasibility
    width = costs.shape[1]
    free = feasibility.components > 0
    rows, cols = np.ogrid[: costs.shape[0], : costs.shape[1]]  # broadcast, not map-sized
    top, left = aligned_cells(rows, cols, feasibility.pure_sides)
    blocks = int(np.count_nonzero(free & (rows == top) & (cols == left)))
    rims = int(np.count_nonzero(free & uniform.rim_mask()))
    gain = rims / max(blocks, 1)
    sizes = feasibility.component_cells.copy()
    sizes[0] = 0
    cells = np.flatnonzero(feasibility.components.ravel() == int(np.argmax(sizes)))
    if cells.size < 2:
        return SearchCosts(rate=0.0, corridor_gain=gain)
    rng = np.random.default_rng(0)
    a, b = rng.choice(cells, size=(2, 64 * SAMPLES))
    distance = np.abs(a // width - b // width) + np.abs(a % width - b % width)
    order = np.argsort(-distance, kind="stable")[:SAMPLES]
    rates = []
    for k in order:
        if distance[k] == 0:
            continue
        search = FinestSearch(
            costs, uniform.sides, divmod(int(a[k]), width), divmod(int(b[k]), width)
        )
        search.advance(SAMPLE_CAP)
        search.close()
        rates.append(search.settled / distance[k])
    return SearchCosts(rate=float(np.median(rates)) if rates else 0.0, corridor_gain=gain)
