"""mapio.render: the grid as a grey PNG."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from mapio.render import occupancy_png


def decode(png: bytes) -> Image.Image:
    image = Image.open(io.BytesIO(png))
    image.load()
    return image


def test_png_is_one_grey_pixel_per_cell_row_0_on_top() -> None:
    occupancy = np.array([[0.0, 0.5, 1.0], [1.0, 0.2, 0.0]])
    image = decode(occupancy_png(occupancy))
    assert (image.format, image.mode, image.size) == ("PNG", "L", (3, 2))
    np.testing.assert_array_equal(np.asarray(image), [[255, 128, 0], [0, 204, 255]])


@pytest.mark.parametrize("shape", [(37, 61), (200, 3)])
def test_png_greys_follow_round_255_times_one_minus_p(shape: tuple[int, int]) -> None:
    occupancy = np.random.default_rng(7).random(shape)
    greys = np.asarray(decode(occupancy_png(occupancy)))
    np.testing.assert_array_equal(greys, np.rint(255 * (1 - occupancy)).astype(np.uint8))


def test_png_of_a_non_grid_is_refused() -> None:
    with pytest.raises(ValueError, match="2-D"):
        occupancy_png(np.zeros(4))
