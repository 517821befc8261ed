"""Cell costs c(x), the big M, and abstract block costs.

Paper, Problem ``prob:frp_approx``, eq. ``eq:FRPcost``: a cell costs
``lambda1 + lambda2 p(y = 1 | x)`` when it is epsilon-feasible (p <= epsilon)
and ``M = 2^(d l) (lambda1 + epsilon lambda2) + gamma`` otherwise, with d = 2 and
gamma = 2. Eq. ``eq:defOfAbstractV`` averages costs up the tree, and eq.
``eq:abstractObjectiveFunction`` charges a leaf ``2^(d r(n)) V(n)``, which by
Fact ``fact:vLeafsRelation`` is the sum of c over the block's cells; padding
costs nothing, so a block costs the sum over its real cells. A block is an
epsilon-obstacle when ``V(n) > lambda1 + epsilon lambda2`` (Prop.
``prop:vEpsAndObs``), i.e. when it holds a cell with p > epsilon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_core.grid import Grid, level_offsets

__all__ = ["GAMMA", "BlockCosts", "CostParameters", "block_costs", "cell_costs"]

GAMMA = 2.0
"""The paper's gamma > 0 in M (it uses 2)."""


@dataclass(frozen=True)
class CostParameters:
    """epsilon, lambda1 and lambda2 of Problem 1, validated.

    Defaults are the paper's numerical example.

    Raises
    ------
    ValueError
        If epsilon is outside [0, 1], lambda1 outside (0, 1] or lambda2
        outside [0, 1]; the message starts with the parameter's name.
    """

    epsilon: float = 0.5
    lambda1: float = 0.001
    lambda2: float = 1.0

    def __post_init__(self) -> None:
        for name, value, low_open in (
            ("epsilon", self.epsilon, False),
            ("lambda1", self.lambda1, True),
            ("lambda2", self.lambda2, False),
        ):
            value = float(value)
            low_ok = value > 0.0 if low_open else value >= 0.0
            if not (np.isfinite(value) and low_ok and value <= 1.0):
                interval = "(0, 1]" if low_open else "[0, 1]"
                raise ValueError(f"{name} must be in {interval}, got {value!r}")
            object.__setattr__(self, name, value)

    @property
    def feasible_bound(self) -> float:
        """``lambda1 + epsilon lambda2``: the most an epsilon-feasible cell costs."""
        return self.lambda1 + self.epsilon * self.lambda2

    def big_m(self, levels: int) -> float:
        """M of eq. ``eq:FRPcost`` for a 2^l x 2^l quadtree."""
        return 4.0**levels * self.feasible_bound + GAMMA


def cell_costs(grid: Grid, params: CostParameters) -> np.ndarray:
    """c(x) for every real cell (eq. ``eq:FRPcost``), shape (height, width)."""
    occ = grid.occupancy
    return np.where(
        occ <= params.epsilon, params.lambda1 + params.lambda2 * occ, params.big_m(grid.levels)
    )


@dataclass(frozen=True, eq=False)
class BlockCosts:
    """Abstract costs of every node for one (grid, epsilon, lambda).

    Attributes
    ----------
    cost : ndarray of float64, shape (n_nodes,)
        ``2^(d r(n)) V(n)``, the sum of c over the block's real cells, by
        node id (see :mod:`planner_core.grid`); read-only.
    obstacle : ndarray of bool, shape (n_nodes,)
        ``V(n) > lambda1 + epsilon lambda2``; read-only.
    params : CostParameters
    big_m : float
    levels : int
    """

    cost: np.ndarray
    obstacle: np.ndarray
    params: CostParameters
    big_m: float
    levels: int

    def value(self) -> np.ndarray:
        """V(n) of eq. ``eq:defOfAbstractV`` for every node."""
        offsets = level_offsets(self.levels)
        depth = np.repeat(np.arange(self.levels + 1), np.diff(offsets))
        return self.cost / 4.0 ** (self.levels - depth)


def block_costs(grid: Grid, params: CostParameters) -> BlockCosts:
    """Sum the cell costs up the quadtree, level by level.

    Sums of non-negative terms never fall below a term, so a block holding an
    infeasible cell costs at least M in floating point too, which keeps
    Prop. ``prop:epsFeasibleAbsPath`` (J < M exactly for epsilon-feasible
    paths) exact.

    Parameters
    ----------
    grid : Grid
    params : CostParameters

    Returns
    -------
    BlockCosts
    """
    levels = grid.levels
    offsets = level_offsets(levels)
    cost = np.empty(offsets[levels + 1])
    level = np.zeros((grid.side, grid.side))
    level[: grid.height, : grid.width] = cell_costs(grid, params)
    for depth in range(levels, -1, -1):
        cost[offsets[depth] : offsets[depth + 1]] = level.ravel()
        if depth:
            n = level.shape[0] // 2
            level = level.reshape(n, 2, n, 2).sum(axis=(1, 3))
    sizes = np.repeat(4.0 ** np.arange(levels, -1, -1), np.diff(offsets))
    obstacle = cost > sizes * params.feasible_bound
    cost.setflags(write=False)
    obstacle.setflags(write=False)
    return BlockCosts(
        cost=cost, obstacle=obstacle, params=params, big_m=params.big_m(levels), levels=levels
    )
