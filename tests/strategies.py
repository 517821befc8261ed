"""Hypothesis strategies shared by the planner_core property tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

# Values that make uniform blocks, exact thresholds (p == epsilon) and obstacles
# common, mixed with arbitrary probabilities.
_VALUES = st.one_of(
    st.sampled_from([0.0, 0.0, 0.25, 0.5, 1.0]),
    st.floats(min_value=0.0, max_value=1.0, allow_nan=False),
)


@st.composite
def shapes(draw: st.DrawFn, max_side: int = 12) -> tuple[int, int]:
    """Grid shapes: any up to max_side x max_side, and long strips (1 x N, N x 1, 3 x 17, ...).

    Strips cover the map with many tiles side by side, some ending in padding.
    """
    long_side = 3 * max_side
    height, width = draw(
        st.one_of(
            st.tuples(st.integers(1, max_side), st.integers(1, max_side)),
            st.tuples(st.integers(1, 4), st.integers(max_side, long_side)),
        )
    )
    return (height, width) if draw(st.booleans()) else (width, height)


@st.composite
def grids(draw: st.DrawFn, max_side: int = 12) -> np.ndarray:
    """Occupancy grids of the :func:`shapes` up to max_side (and strips of 3 max_side)."""
    return draw(hnp.arrays(np.float64, draw(shapes(max_side)), elements=_VALUES))


@st.composite
def blocky_grids(draw: st.DrawFn, max_side: int = 40) -> np.ndarray:
    """Piecewise-constant grids: a few values, each repeated over a square patch.

    The patches are shifted against the quadtree and cropped, so the map has
    large uniform blocks of every size, cut by padding and by their neighbours.
    """
    factor = draw(st.integers(2, 8))
    coarse = draw(
        hnp.arrays(
            np.float64,
            (draw(st.integers(1, 6)), draw(st.integers(1, 6))),
            elements=st.sampled_from([0.0, 0.0, 0.1, 0.5, 0.9, 1.0]),
        )
    )
    fine = np.repeat(np.repeat(coarse, factor, axis=0), factor, axis=1)
    top = draw(st.integers(0, factor - 1))
    left = draw(st.integers(0, factor - 1))
    height = draw(st.integers(1, min(max_side, fine.shape[0] - top)))
    width = draw(st.integers(1, min(max_side, fine.shape[1] - left)))
    return fine[top : top + height, left : left + width].copy()


@st.composite
def cells(draw: st.DrawFn, occupancy: np.ndarray) -> tuple[int, int]:
    """A real cell of the grid."""
    height, width = occupancy.shape
    return draw(st.integers(0, height - 1)), draw(st.integers(0, width - 1))


betas = st.floats(min_value=0.5, max_value=1e9, allow_nan=False, allow_infinity=False)
