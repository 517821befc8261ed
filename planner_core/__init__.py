"""The seed paper's method: information-theoretic quadtree abstractions, planned anytime.

Larsson, Maity and Tsiotras, "Information-Theoretic Abstractions for Planning
in Agents with Computational Constraints". A module per concept:

- :mod:`planner_core.numbering`: the node numbering of the forest of tiles;
- :mod:`planner_core.grid`: the occupancy grid, its tiles and padding;
- :mod:`planner_core.information`: Delta I_Y and Delta I_X per interior node;
- :mod:`planner_core.qtree`: Q-tree search as a threshold cut in beta;
- :mod:`planner_core.costs`: c(x), M, block costs and epsilon-obstacles;
- :mod:`planner_core.feasibility`: epsilon-pure blocks and free components;
- :mod:`planner_core.graph`: the leaf graph G(T) and the uniform blocks;
- :mod:`planner_core.heap`: the priority queue of every search;
- :mod:`planner_core.paths`: paths and their waypoints;
- :mod:`planner_core.search`: optimal abstract paths on G(T);
- :mod:`planner_core.finest`: the optimal path on T_W, in slices;
- :mod:`planner_core.landmarks`: lower bounds for the T_W search (landmarks, ALT);
- :mod:`planner_core.corridor`: a feasible corridor of epsilon-pure blocks;
- :mod:`planner_core.schedule`: the default beta schedule;
- :mod:`planner_core.problem`: a problem, checked against a map, and why it may be infeasible;
- :mod:`planner_core.trees`: what a refinement's tree is;
- :mod:`planner_core.rules`: the rules that choose the trees before T_W;
- :mod:`planner_core.budget`: how the trees and the T_W search share the work;
- :mod:`planner_core.termination`: when the loop stops;
- :mod:`planner_core.anytime`: the anytime loop;
- :mod:`planner_core.map`: a grid prepared once for many plans;
- :mod:`planner_core.arrays`: tables read back from plain (memory-mapped) arrays;
- :mod:`planner_core.parallel`: how numba's parallel kernels are run;
- :mod:`planner_core.errors`: the error a bad input raises, naming the input.
"""

from planner_core.anytime import AnytimePlanner, Refinement, plan, plan_steps
from planner_core.costs import (
    BlockCosts,
    CostParameters,
    block_costs,
    cell_costs,
    occupancy_costs,
)
from planner_core.errors import InvalidInputError
from planner_core.grid import Grid, make_grid
from planner_core.map import PlanningMap, prepare_map
from planner_core.paths import Path
from planner_core.problem import Infeasibility, InfeasibleReason, PlanningProblem
from planner_core.termination import Progress, StopReason, Termination
from planner_core.trees import TreeKind, TreeLabel

__all__ = [
    "AnytimePlanner",
    "BlockCosts",
    "CostParameters",
    "Grid",
    "Infeasibility",
    "InfeasibleReason",
    "InvalidInputError",
    "Path",
    "PlanningMap",
    "PlanningProblem",
    "Progress",
    "Refinement",
    "StopReason",
    "Termination",
    "TreeKind",
    "TreeLabel",
    "block_costs",
    "cell_costs",
    "make_grid",
    "occupancy_costs",
    "plan",
    "plan_steps",
    "prepare_map",
]
