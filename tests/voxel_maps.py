"""Voxel maps for the tests, made in memory: a ``.3dmap``'s text and scipy's optimum on it."""

from __future__ import annotations

import numpy as np
import reference

from planner_core import CostParameters


def movingai3d(blocked: np.ndarray) -> bytes:
    """A Moving AI ``.3dmap``: its size, then a line per blocked voxel."""
    lines = ["voxel " + " ".join(map(str, blocked.shape))]
    lines += [f"{x} {y} {z}" for x, y, z in np.argwhere(blocked).tolist()]
    return ("\n".join(lines) + "\n").encode()


def voxel_optimum(blocked: np.ndarray, start: tuple[int, ...], goal: tuple[int, ...]) -> float:
    """The optimal 6-connected path's cost at the default parameters (scipy's Dijkstra)."""
    params = CostParameters()
    costs, _ = reference.reference_cell_costs(
        blocked.astype(float), params.epsilon, params.lambda1, params.lambda2
    )
    return reference.reference_finest_cost(costs, start, goal)


def gapped() -> np.ndarray:
    """A 64 x 64 x 32 volume walled at x = 32 but for a gap in its far corner: the finest
    search outlasts its head start from one side to the other, so trees come first."""
    blocked = np.zeros((64, 64, 32), dtype=bool)
    blocked[32, :56, :] = blocked[32, 56:, :24] = True
    return blocked
