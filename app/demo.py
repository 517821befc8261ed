"""The demo map shipped with the service (``app/data/demo.npy``, see ``app/data/README.md``)."""

from importlib import resources

import numpy as np

DEMO_ID = "demo"
DEMO_NAME = "demo"


def demo_occupancy() -> np.ndarray:
    """The demo grid: 128 x 128 probabilities of occupancy, float64."""
    with resources.files("app").joinpath("data/demo.npy").open("rb") as file:
        return np.load(file, allow_pickle=False)
