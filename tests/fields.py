"""Smooth probabilistic occupancy fields for the service tests whose streams must be anytime.

On small maps and at the default parameters the planner's first refinement is usually the
optimum (its cost model expects the T_W search to be cheap). The stream tests that resume,
cut, cancel or wait for a stream mid-run need several refinements over some time: a smooth
field (blobs of obstacles with probabilistic rims) at epsilon 0.49 has them, since a cost
table for parameters other than the defaults has no cost model, so the trees start at once.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

ANYTIME_EPSILON = 0.49
"""The epsilon the anytime streams of the tests use (see the module docstring)."""


def smooth_field(side: int, seed: int) -> np.ndarray:
    """A side x side field: noise smoothed (sigma side/64), rescaled, p = clip((f - 0.45) 3).

    The corners are free, so (0, 0) -> (side - 1, side - 1) is a feasible long pair for the
    seeds the tests use.
    """
    noise = np.random.default_rng(seed).random((side, side))
    field = ndimage.gaussian_filter(noise, sigma=side / 64)
    field = (field - field.min()) / (field.max() - field.min())
    occupancy = np.clip((field - 0.45) * 3.0, 0.0, 1.0)
    occupancy[:4, :4] = 0.0
    occupancy[-4:, -4:] = 0.0
    return np.round(occupancy, 3)
