"""mapio's pieces: the world frame, the number parsers, and hostile files refused cheaply."""

from __future__ import annotations

import struct
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_mapfiles import DATA, pgm_p5, png, ros_yaml

from mapio import (
    InvalidValueError,
    MapFileError,
    WorldFrame,
    checked_float,
    checked_int,
    parse_float,
    parse_int,
    read_map,
)

# --------------------------------------------------------------------------- #
# The world frame
# --------------------------------------------------------------------------- #


def frame(height: int = 4, width: int = 3, res: float = 1.0, origin=(0.0, 0.0, 0.0)):
    return WorldFrame.checked(res, origin, height, width, "file")


def test_cell_centre_follows_map_server_frame():
    f = frame(height=4, res=0.5, origin=(-10.0, -5.0, 0.0))
    # The bottom-left cell of a 4-row map is row 3, col 0.
    assert f.cell_centre(3, 0) == pytest.approx((-9.75, -4.75))
    assert f.cell_centre(0, 0) == pytest.approx((-9.75, -3.25))
    assert f.cell_centre(0, 2) == pytest.approx((-8.75, -3.25))


def test_to_cell_inverts_cell_centre():
    f = frame(height=7, width=9, res=0.05, origin=(1.25, -3.5, 0.0))
    for row in range(7):
        for col in range(9):
            assert f.to_cell(*f.cell_centre(row, col)) == (row, col)


def test_to_cell_edges_and_outside():
    f = frame()
    assert f.to_cell(0.0, 0.0) == (3, 0)  # the lower-left corner
    assert f.to_cell(2.999, 3.999) == (0, 2)
    for x, y in [(-0.001, 1.0), (1.0, -0.001), (1.0, 4.0), (3.0, 1.0), (float("nan"), 1.0)]:
        assert f.to_cell(x, y) is None
    assert f.extent == (0.0, 3.0, 0.0, 4.0)


def test_a_frame_with_a_yaw_converts_no_points():
    f = frame(origin=(0.0, 0.0, 0.1))
    assert not f.converts_points
    with pytest.raises(ValueError, match="yaw 0"):
        f.to_cell(0.5, 0.5)


def test_world_frame_on_turtlebot3():
    m = read_map(
        (DATA / "turtlebot3_map.pgm").read_bytes(), (DATA / "turtlebot3_map.yaml").read_bytes()
    )
    h, _ = m.occupancy.shape
    # The map's world origin (0, 0) is 10 m right of and 10 m above the lower-left corner.
    row, col = m.frame.to_cell(0.0, 0.0)
    assert (row, col) == (h - 1 - 200, 200)
    assert m.frame.cell_centre(row, col) == pytest.approx((0.025, 0.025))


def test_block_centres_of_cells_are_cell_centres_bit_for_bit():
    f = frame(height=384, width=384, res=0.05, origin=(-10.0, -10.0, 0.0))
    cells = np.array([[0, 0, 1], [193, 160, 1], [383, 383, 1], [17, 250, 1]])
    xs, ys = f.block_centres(cells[:, 0], cells[:, 1], cells[:, 2])
    for (row, col, _), x, y in zip(cells, xs, ys, strict=True):
        assert (x, y) == f.cell_centre(int(row), int(col))


def test_block_centres_are_clipped_to_the_map():
    f = frame(height=3, width=5, origin=(1.0, 2.0, 0.0))
    # 3 rows x 5 cols of 1 m, padded to 8 x 8.
    blocks = np.array([[0, 0, 8], [0, 4, 4], [2, 0, 2], [0, 0, 2]])
    xs, ys = f.block_centres(blocks[:, 0], blocks[:, 1], blocks[:, 2])
    # root: the whole map, centre (1 + 2.5, 2 + 1.5); (0, 4, 4): col 4 only, rows 0..2;
    # (2, 0, 2): row 2 only (the bottom row), cols 0..1; (0, 0, 2): all real.
    np.testing.assert_array_equal(xs, [3.5, 5.5, 2.0, 2.0])
    np.testing.assert_array_equal(ys, [3.5, 3.5, 2.5, 4.0])


@pytest.mark.parametrize(
    ("resolution", "origin", "fragment"),
    [
        (5e-324, (0.0, 0.0, 0.0), "resolution (metres per cell) must be in [1e-09, 1e+06]"),
        (0.0, (0.0, 0.0, 0.0), "must be in [1e-09, 1e+06], got 0"),
        (float("inf"), (0.0, 0.0, 0.0), "must be finite"),
        (True, (0.0, 0.0, 0.0), "must be a number, got True"),
        (0.05, (1e308, 0.0, 0.0), "origin x must be in [-1e+09, 1e+09]"),
        (0.05, (0.0, float("nan"), 0.0), "origin y must be finite"),
        (0.05, (0.0, 0.0), "origin must be a list of 3 numbers"),
        (0.05, (0.0, 0.0, "north"), "origin yaw must be a decimal number"),
    ],
)
def test_frames_no_map_has_are_refused(resolution, origin, fragment):
    with pytest.raises(InvalidValueError) as exc_info:
        WorldFrame.checked(resolution, origin, 10, 10, "yaml")
    assert exc_info.value.field == "yaml"
    assert fragment in exc_info.value.reason


# --------------------------------------------------------------------------- #
# The number parsers
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    "text",
    ["", " ", "1.5", "1e3", "0x10", "\u0663", "\u00b2", "1" * 19, "9" * 5000, "+", "1 2", "true"],
)
def test_parse_int_refuses_what_is_not_a_short_ascii_integer(text):
    with pytest.raises(InvalidValueError) as exc_info:
        parse_int(text, "start")
    assert exc_info.value.field == "start"
    assert len(exc_info.value.reason) < 200


@given(st.integers(min_value=-(10**18) + 1, max_value=10**18 - 1))
def test_parse_int_reads_every_int64_sized_integer(value):
    assert parse_int(f" {value} ", "width") == value
    assert parse_int(str(value).encode(), "width") == value


@pytest.mark.parametrize(
    "text",
    ["inf", "-inf", "nan", "1e400", "0x1p3", "\u0661.\u0665", "1,5", "", ".", "e5", "1" * 70],
)
def test_parse_float_refuses_non_finite_and_non_decimal(text):
    with pytest.raises(InvalidValueError) as exc_info:
        parse_float(text, "goal_xy")
    assert exc_info.value.field == "goal_xy"


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_parse_float_reads_every_finite_float_repr(value):
    assert parse_float(repr(value), "x") == value


def test_checked_numbers_refuse_booleans_and_huge_integers():
    for bad in (True, False, "1", None, [1], 10**18, float("nan")):
        with pytest.raises(InvalidValueError):
            checked_int(bad, "info.width")
    for bad in (True, None, "1.5", float("inf"), 10**30):
        with pytest.raises(InvalidValueError):
            checked_float(bad, "lambda2")
    assert checked_float("1.5", "x", text_allowed=True) == 1.5
    assert checked_int(7, "n", minimum=1, maximum=7) == 7
    with pytest.raises(InvalidValueError, match=r"must be in \[1, 6\], got 7"):
        checked_int(7, "n", minimum=1, maximum=6)


# --------------------------------------------------------------------------- #
# Hostile files: refused before anything large is built
# --------------------------------------------------------------------------- #

BILLION_LAUGHS = (Path(__file__).parent / "data" / "billion_laughs.yaml").read_bytes()
"""A map YAML whose aliases would expand to 9^7 * 3 strings (the bench reads it too)."""


def read_error(data: bytes, yaml_text: bytes | None = None) -> MapFileError:
    with pytest.raises(MapFileError) as exc_info:
        read_map(data, yaml_text)
    return exc_info.value


def test_a_billion_laughs_yaml_is_refused_at_once_and_in_little_memory():
    pixels = np.full((4, 4), 254, dtype=np.uint8)
    tracemalloc.start()
    try:
        err = read_error(pgm_p5(pixels), BILLION_LAUGHS)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert err.field == "yaml"
    # Refused at the first anchor, before any alias is expanded: the expansion would
    # take gigabytes, the refusal takes under a megabyte.
    assert err.reason == "map YAML: anchors (&a) are not accepted (at 'a')"
    assert peak < 1_000_000


@pytest.mark.parametrize(
    ("yaml_text", "reason"),
    [
        (b"image: m.pgm\norigin: [1, *x]\n", "aliases (*name) are not accepted (at 'origin[1]')"),
        (
            b"image: !!python/object:os.system m.pgm\n",
            "tags (tag:yaml.org,2002:python/object:os.system) are not accepted (at 'image')",
        ),
        (
            b"image: m.pgm\nresolution: !!float 0.05\n",
            "tags (tag:yaml.org,2002:float) are not accepted (at 'resolution')",
        ),
        (b"origin: [[[[1]]]]\n", "nested more than 4 levels (at 'origin[0][0][0]')"),
        (b"? [a, b]\n: 1\n", "keys must be plain names (at the top level)"),
        (b"image: " + b"m" * 2000 + b"\n", "a value of 2000 characters (at 'image')"),
    ],
)
def test_yaml_without_aliases_tags_or_depth(yaml_text, reason):
    err = read_error(pgm_p5(np.zeros((2, 2), dtype=np.uint8)), yaml_text)
    assert err.field == "yaml"
    assert err.reason == f"map YAML: {reason}"


def test_a_huge_yaml_is_refused_unread():
    err = read_error(pgm_p5(np.zeros((2, 2), dtype=np.uint8)), ros_yaml() + b"#" * 70_000)
    assert err.field == "yaml" and "over the 65536" in err.reason


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (b"negate: " + b"9" * 5000, "map YAML:"),
        (b"negate: 2", "'negate' (0/1 or true/false) must be in [0, 1], got 2"),
    ],
)
def test_yaml_numbers_go_through_the_parsers(text, fragment):
    yaml_text = ros_yaml().replace(b"negate: 0", text)
    err = read_error(pgm_p5(np.zeros((2, 2), dtype=np.uint8)), yaml_text)
    assert err.field == "yaml" and fragment in err.reason
    assert len(err.reason) < 200


def png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def truncated_png() -> bytes:
    """64 x 64 grey, its IDAT a complete zlib stream of only 10 rows, then IEND."""
    rows = b"".join(b"\x00" + bytes([200]) * 64 for _ in range(10))
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", struct.pack(">IIBBBBB", 64, 64, 8, 0, 0, 0, 0))
        + png_chunk(b"IDAT", zlib.compress(rows))
        + png_chunk(b"IEND", b"")
    )


def test_a_png_whose_data_stops_early_is_refused_not_filled_with_obstacles():
    data = truncated_png()
    err = read_error(data)
    assert err.field == "file"
    assert err.reason == (
        "PNG data: truncated 64x64 image: its compressed data inflates to 650 of the 4160 "
        "bytes the header announces"
    )


@pytest.mark.parametrize("interlaced", [False, True])
def test_complete_pngs_pass_the_structural_check(interlaced):
    from PIL import Image

    pixels = np.random.default_rng(3).integers(0, 256, size=(37, 53), dtype=np.uint8)
    if interlaced:
        import io

        buffer = io.BytesIO()
        Image.fromarray(pixels).save(buffer, format="PNG", interlace=1)
        data = buffer.getvalue()
    else:
        data = png(pixels)
    np.testing.assert_allclose(read_map(data).occupancy, 1.0 - pixels / 255.0)


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (
            b"type octile\nheight " + b"9" * 5000 + b"\nwidth 2\nmap\n",
            "line 2: height must be an integer",
        ),
        (b"type octile\nheight \xc2\xb2\nwidth 2\nmap\n", "line 2: height must be an integer"),
        (b"P5\n" + b"9" * 5000 + b" 2\n255\n", "PGM header: width (at byte 3) must be an integer"),
        (b'{"info": {"width": ' + b"9" * 5000 + b', "height": 1}}', "OccupancyGrid JSON:"),
        (b'{"info": {"width": true, "height": 1}}', "'info.width' must be an integer, got True"),
    ],
)
def test_header_numbers_go_through_the_parsers(data, fragment):
    err = read_error(data)
    assert err.field == "file"
    assert fragment in err.reason
    assert len(err.reason) < 300
