"""Tests for mapio.read_map: map files -> probabilistic occupancy grids.

Expected values for the ROS map_server rules are worked out by hand from nav2's
``nav2_map_server/src/map_io.cpp`` (``loadMapFromFile``, per-pixel version):

    shade = mean(R, G, B [, alpha in trinary mode]) / max
    occ   = negate ? shade : 1 - shade
    trinary: occupied_thresh < occ -> 100; occ < free_thresh -> 0; else -1
    scale:   alpha != opaque -> -1; thresholds as trinary; else
             rint((occ - free) / (occupied - free) * 100)
    raw:     round(shade * 255) if in 0..100 else -1   (negate unused)
"""

from __future__ import annotations

import io
import json
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from mapio import (
    DEFAULT_UNKNOWN,
    LoadedMap,
    MapFileError,
    MapTooLargeError,
    read_map,
)

DATA = Path(__file__).resolve().parent / "data"
"""The real map files the tests read (see data/SOURCES.md)."""

U = DEFAULT_UNKNOWN


# --------------------------------------------------------------------------- #
# Helpers
# --------------------------------------------------------------------------- #


def pgm_p5(pixels: np.ndarray, maxval: int = 255) -> bytes:
    h, w = pixels.shape
    header = f"P5\n# test\n{w} {h}\n{maxval}\n".encode()
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    return header + pixels.astype(dtype).tobytes()


def pgm_p2(pixels: np.ndarray, maxval: int = 255) -> bytes:
    h, w = pixels.shape
    rows = "\n".join(" ".join(str(int(v)) for v in row) for row in pixels)
    return f"P2\n# plain\n{w} {h}\n{maxval}\n{rows}\n".encode()


def png(pixels: np.ndarray, mode: str | None = None) -> bytes:
    buf = io.BytesIO()
    img = Image.fromarray(pixels) if mode is None else Image.fromarray(pixels).convert(mode)
    img.save(buf, format="PNG")
    return buf.getvalue()


def ros_yaml(
    *,
    mode: str | None = None,
    negate: int = 0,
    occupied: float = 0.65,
    free: float = 0.25,
    resolution: float = 0.1,
    origin: str = "[1.5, -2.0, 0.0]",
    drop: tuple[str, ...] = (),
) -> bytes:
    lines = {
        "image": "map.pgm",
        "resolution": str(resolution),
        "origin": origin,
        "negate": str(negate),
        "occupied_thresh": str(occupied),
        "free_thresh": str(free),
    }
    if mode is not None:
        lines["mode"] = mode
    return "".join(f"{k}: {v}\n" for k, v in lines.items() if k not in drop).encode()


def grey_row(values: list[int]) -> np.ndarray:
    return np.array([values], dtype=np.uint8)


def movingai(rows: list[str], height: int | None = None, width: int | None = None) -> bytes:
    h = len(rows) if height is None else height
    w = len(rows[0]) if width is None else width
    return ("type octile\n" + f"height {h}\nwidth {w}\nmap\n" + "\n".join(rows) + "\n").encode()


def npy(arr: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=allow_pickle)
    return buf.getvalue()


def occupancy_json(width: int, height: int, data: list, **info_extra) -> bytes:
    info = {
        "width": width,
        "height": height,
        "resolution": 0.05,
        "origin": {
            "position": {"x": -3.0, "y": 4.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }
    info.update(info_extra)
    return json.dumps({"header": {"frame_id": "map"}, "info": info, "data": data}).encode()


def error(data: bytes, yaml_text: bytes | None = None, **kw) -> MapFileError:
    with pytest.raises(MapFileError) as exc_info:
        read_map(data, yaml_text, **kw)
    return exc_info.value


# --------------------------------------------------------------------------- #
# Real ROS maps
# --------------------------------------------------------------------------- #


def load_ros(name: str) -> tuple[LoadedMap, np.ndarray]:
    pgm = (DATA / f"{name}.pgm").read_bytes()
    loaded = read_map(pgm, (DATA / f"{name}.yaml").read_bytes())
    with Image.open(io.BytesIO(pgm)) as img:  # an independent decoder for the raw pixels
        pixels = np.asarray(img)
    return loaded, pixels


def test_turtlebot3_map():
    m, pixels = load_ros("turtlebot3_map")
    assert m.source_format == "ros_map_server"
    assert m.occupancy.shape == (384, 384)
    assert m.occupancy.dtype == np.float64
    assert m.frame.resolution == pytest.approx(0.05)
    assert m.frame.origin == (-10.0, -10.0, 0.0)
    # free_thresh 0.196, occupied_thresh 0.65:
    # 0 -> occ 1.0 occupied; 254 -> occ 0.0039 free;
    # 205 -> occ 1 - 205/255 = 0.19608, not < 0.196, so unknown.
    assert m.occupancy[132, 184] == 1.0 and pixels[132, 184] == 0
    assert m.occupancy[132, 185] == 0.0 and pixels[132, 185] == 254
    assert m.occupancy[0, 0] == U and pixels[0, 0] == 205
    expected = np.select([pixels == 0, pixels == 254], [1.0, 0.0], U)
    np.testing.assert_array_equal(m.occupancy, expected)
    assert set(np.unique(pixels)) == {0, 205, 254}


def test_depot_grey_205_loads_as_free():
    m, pixels = load_ros("depot")
    assert m.occupancy.shape == (307, 604)  # the PGM says 604 wide, 307 high
    assert m.frame.resolution == pytest.approx(0.05)
    assert m.frame.origin == (0.0, 0.0, 0.0)
    # The documented nav2 pitfall: free_thresh 0.25 > 1 - 205/255 = 0.196,
    # so the picture's grey "unknown" pixels are free.
    assert pixels[0, 0] == 205 and m.occupancy[0, 0] == 0.0
    assert pixels[0, 157] == 0 and m.occupancy[0, 157] == 1.0
    assert pixels[0, 226] == 254 and m.occupancy[0, 226] == 0.0
    assert not np.any(m.occupancy == U)
    np.testing.assert_array_equal(m.occupancy == 1.0, pixels == 0)


def test_lse_arena():
    m, pixels = load_ros("lse_arena")
    assert m.occupancy.shape == (60, 80)
    assert m.frame.resolution == pytest.approx(0.05)
    assert m.frame.origin == (0.0, 0.0, 0.0)
    assert pixels[0, 0] == 0 and m.occupancy[0, 0] == 1.0
    assert pixels[1, 1] == 255 and m.occupancy[1, 1] == 0.0
    # 239 -> occ 0.0627 < 0.196: free
    assert pixels[39, 22] == 239 and m.occupancy[39, 22] == 0.0
    np.testing.assert_array_equal(m.occupancy, (pixels == 0).astype(float))


def test_ros_map_row_zero_is_top_of_picture():
    """No flip for images: the picture's top row stays row 0 (the map's max y)."""
    m, pixels = load_ros("turtlebot3_map")
    top_black = np.flatnonzero(pixels.min(axis=1) == 0)[0]
    assert np.flatnonzero(m.occupancy.max(axis=1) == 1.0)[0] == top_black


def test_real_pgm_as_png_and_plain_image():
    m, pixels = load_ros("turtlebot3_map")
    yaml_text = (DATA / "turtlebot3_map.yaml").read_bytes()
    via_png = read_map(png(pixels), yaml_text)
    np.testing.assert_array_equal(via_png.occupancy, m.occupancy)
    bare = read_map((DATA / "turtlebot3_map.pgm").read_bytes())
    assert bare.source_format == "image"
    assert bare.frame is None
    np.testing.assert_allclose(bare.occupancy, 1.0 - pixels / 255.0)


# --------------------------------------------------------------------------- #
# Real Moving AI maps
# --------------------------------------------------------------------------- #


def scen_problems(name: str) -> np.ndarray:
    """Columns: width, height, start x, start y, goal x, goal y (x = col, y = row)."""
    lines = (DATA / name).read_text().splitlines()
    assert lines[0].startswith("version")
    rows = [ln.split("\t") for ln in lines[1:] if ln.strip()]
    return np.array([[int(v) for v in r[2:8]] for r in rows])


@pytest.mark.parametrize(
    ("map_name", "scen", "shape", "blocked", "free"),
    [
        ("random-32-32-10.map", "random-32-32-10-random-1.scen", (32, 32), (0, 7), (0, 0)),
    ],
)
def test_movingai_real(map_name, scen, shape, blocked, free):
    m = read_map((DATA / map_name).read_bytes())
    assert m.source_format == "movingai"
    assert m.occupancy.shape == shape
    assert m.frame is None
    assert m.occupancy[blocked] == 1.0
    assert m.occupancy[free] == 0.0
    assert set(np.unique(m.occupancy)) <= {0.0, 1.0}
    if scen is not None:
        problems = scen_problems(scen)
        # every problem's header sizes match the map: width = cols, height = rows
        assert np.all(problems[:, 0] == shape[1]) and np.all(problems[:, 1] == shape[0])
        # every start and goal is a passable cell
        assert np.all(m.occupancy[problems[:, 3], problems[:, 2]] == 0.0)
        assert np.all(m.occupancy[problems[:, 5], problems[:, 4]] == 0.0)


def test_movingai_counts_match_text():
    text = (DATA / "random-32-32-10.map").read_text().splitlines()[4 : 4 + 32]
    m = read_map((DATA / "random-32-32-10.map").read_bytes())
    blocked = sum(row.count("T") + row.count("@") for row in text)
    assert int(m.occupancy.sum()) == blocked


# --------------------------------------------------------------------------- #
# Synthetic PGM / PNG under nav2's rules
# --------------------------------------------------------------------------- #

# 8-bit grey values with occupied 0.65 / free 0.25 (occ = 1 - v/255):
#   0 -> occ 1.0 (occupied)   89 -> 0.65098 (occupied)   90 -> 0.64706 (unknown)
#   191 -> 0.25098 (unknown)  192 -> 0.24706 (free)      255 -> 0.0 (free)
TRINARY_VALUES = [0, 89, 90, 191, 192, 255]
TRINARY_EXPECTED = [1.0, 1.0, U, U, 0.0, 0.0]

# negate: occ = v/255: 63 -> 0.2471 free, 64 -> 0.2510 unknown,
#   165 -> 0.6471 unknown, 166 -> 0.6510 occupied
NEGATE_VALUES = [0, 63, 64, 165, 166, 255]
NEGATE_EXPECTED = [0.0, 0.0, U, U, 1.0, 1.0]


@pytest.mark.parametrize("encode", [pgm_p5, pgm_p2, png], ids=["P5", "P2", "PNG"])
def test_trinary_8bit(encode):
    m = read_map(encode(grey_row(TRINARY_VALUES)), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [TRINARY_EXPECTED])
    assert m.frame.resolution == pytest.approx(0.1)
    assert m.frame.origin == (1.5, -2.0, 0.0)
    assert m.source_format == "ros_map_server"


@pytest.mark.parametrize("encode", [pgm_p5, pgm_p2, png], ids=["P5", "P2", "PNG"])
def test_trinary_negate(encode):
    m = read_map(encode(grey_row(NEGATE_VALUES)), ros_yaml(negate=1))
    np.testing.assert_array_equal(m.occupancy, [NEGATE_EXPECTED])


def test_mode_is_trinary_by_default_and_case_insensitive():
    data = pgm_p5(grey_row(TRINARY_VALUES))
    default = read_map(data, ros_yaml()).occupancy
    np.testing.assert_array_equal(read_map(data, ros_yaml(mode="Trinary")).occupancy, default)


def test_negate_as_bool():
    data = pgm_p5(grey_row(NEGATE_VALUES))
    yaml_text = ros_yaml().replace(b"negate: 0", b"negate: true")
    np.testing.assert_array_equal(read_map(data, yaml_text).occupancy, [NEGATE_EXPECTED])


def test_unknown_value_is_configurable():
    m = read_map(pgm_p5(grey_row(TRINARY_VALUES)), ros_yaml(), unknown=0.7)
    np.testing.assert_array_equal(m.occupancy, [[1.0, 1.0, 0.7, 0.7, 0.0, 0.0]])


@pytest.mark.parametrize("encode", [pgm_p5, pgm_p2], ids=["P5", "P2"])
def test_pgm_16bit(encode):
    # maxval 1000: shade = v / 1000. 300 -> occ 0.7 occupied, 700 -> 0.3 unknown,
    # 900 -> 0.1 free; maxval 65535: 32768 -> occ 0.49999 unknown.
    m = read_map(encode(np.array([[300, 700, 900, 0, 1000]]), maxval=1000), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, U, 0.0, 1.0, 0.0]])
    m = read_map(encode(np.array([[0, 32768, 65535]]), maxval=65535), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, U, 0.0]])


def test_pgm_small_maxval_scales_shade():
    # maxval 10, 8-bit samples: 3 -> shade 0.3, occ 0.7 occupied; 8 -> occ 0.2 free
    m = read_map(pgm_p5(np.array([[3, 5, 8]]), maxval=10), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, U, 0.0]])


def test_scale_mode():
    # occupied 0.65, free 0.25, band 0.4: value = rint((occ - 0.25) / 0.4 * 100)
    #   90:  occ 0.647059 -> 99.26 -> 99      100: occ 0.607843 -> 89.46 -> 89
    #   128: occ 0.498039 -> 62.01 -> 62      150: occ 0.411765 -> 40.44 -> 40
    #   191: occ 0.250980 ->  0.25 -> 0       89 -> 100 (over), 192 -> 0 (under)
    values = [0, 89, 90, 100, 128, 150, 191, 192, 255]
    expected = [1.0, 1.0, 0.99, 0.89, 0.62, 0.40, 0.0, 0.0, 0.0]
    for encode in (pgm_p5, pgm_p2, png):
        m = read_map(encode(grey_row(values)), ros_yaml(mode="scale"))
        np.testing.assert_allclose(m.occupancy, [expected], rtol=0, atol=1e-12)


def test_scale_mode_negate():
    # negate: occ = v/255; 128 -> 0.501961 -> (0.251961 / 0.4) * 100 = 62.99 -> 63
    m = read_map(pgm_p5(grey_row([0, 128, 255])), ros_yaml(mode="scale", negate=1))
    np.testing.assert_allclose(m.occupancy, [[0.0, 0.63, 1.0]], rtol=0, atol=1e-12)


def test_scale_mode_non_opaque_is_unknown():
    rgba = np.array(
        [[[0, 0, 0, 255], [0, 0, 0, 254], [128, 128, 128, 255], [255, 255, 255, 0]]],
        dtype=np.uint8,
    )
    m = read_map(png(rgba), ros_yaml(mode="scale"))
    np.testing.assert_allclose(m.occupancy, [[1.0, U, 0.62, U]], rtol=0, atol=1e-12)
    la = np.array([[[0, 255], [0, 100], [128, 255]]], dtype=np.uint8)
    m = read_map(png(la), ros_yaml(mode="scale"))
    np.testing.assert_allclose(m.occupancy, [[1.0, U, 0.62]], rtol=0, atol=1e-12)


def test_trinary_rgb_averages_channels():
    # shade = (R + G + B) / 3 / 255
    #   (255, 0, 0): shade 1/3, occ 0.667 > 0.65 -> occupied
    #   (255, 255, 0): shade 2/3, occ 0.333 -> unknown
    #   (200, 220, 240): shade 220/255, occ 0.137 < 0.25 -> free
    rgb = np.array([[[255, 0, 0], [255, 255, 0], [200, 220, 240]]], dtype=np.uint8)
    m = read_map(png(rgb), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, U, 0.0]])


def test_trinary_alpha_is_averaged_in():
    # nav2 trinary with an alpha channel: shade = (R + G + B + A) / 4 / 255
    #   (0,0,0,255): 0.25 -> occ 0.75 occupied       (0,0,0,0): occ 1.0 occupied
    #   (255,255,255,0): 0.75 -> occ 0.25, not < 0.25: unknown
    #   (40,40,40,255): 375/1020 -> occ 0.632 unknown (without alpha it would be 0.843)
    #   (20,20,20,255): 315/1020 -> occ 0.691 occupied
    #   (255,255,255,255): occ 0 free
    rgba = np.array(
        [
            [
                [0, 0, 0, 255],
                [0, 0, 0, 0],
                [255, 255, 255, 0],
                [40, 40, 40, 255],
                [20, 20, 20, 255],
                [255, 255, 255, 255],
            ]
        ],
        dtype=np.uint8,
    )
    m = read_map(png(rgba), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, 1.0, U, U, 1.0, 0.0]])
    # grey + alpha: R = G = B = grey, so (3 * grey + A) / 4
    la = np.array([[[40, 255], [20, 255], [255, 0]]], dtype=np.uint8)
    m = read_map(png(la), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[U, 1.0, U]])


def test_raw_mode():
    # raw: value = round(shade * 255) = the 8-bit grey itself; 0..100 kept, else unknown
    values = [0, 50, 100, 101, 200, 255]
    expected = [0.0, 0.5, 1.0, U, U, U]
    for encode in (pgm_p5, pgm_p2, png):
        m = read_map(encode(grey_row(values)), ros_yaml(mode="raw"))
        np.testing.assert_array_equal(m.occupancy, [expected])
    # negate is not used in raw mode
    m = read_map(pgm_p5(grey_row(values)), ros_yaml(mode="raw", negate=1))
    np.testing.assert_array_equal(m.occupancy, [expected])


def test_raw_mode_16bit_and_colour():
    # 16-bit: shade * 255 = v / 257; 12850 -> 50.0, 12978 -> 50.498 -> 50,
    # 12979 -> 50.502 -> 51, 257 * 101 -> 101 unknown
    grey16 = np.array([[12850, 12978, 12979, 257 * 101]], dtype=np.uint16)
    for data in (pgm_p5(grey16, maxval=65535), png(grey16)):
        m = read_map(data, ros_yaml(mode="raw"))
        np.testing.assert_array_equal(m.occupancy, [[0.50, 0.50, 0.51, U]])
    # colour: mean of R, G, B; alpha ignored (not averaged in outside trinary)
    #   (10, 20, 31): 20.33 -> 20; (1, 1, 2): 1.33 -> 1; (50, 50, 50, alpha 0): 50
    rgba = np.array([[[10, 20, 31, 255], [1, 1, 2, 255], [50, 50, 50, 0]]], dtype=np.uint8)
    m = read_map(png(rgba), ros_yaml(mode="raw"))
    np.testing.assert_array_equal(m.occupancy, [[0.20, 0.01, 0.50]])


def test_png_16bit_grey_trinary():
    grey16 = np.array([[0, 32768, 65535]], dtype=np.uint16)
    m = read_map(png(grey16), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, U, 0.0]])


def test_png_palette_and_bilevel():
    grey = grey_row(TRINARY_VALUES)
    m = read_map(png(grey, mode="P"), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [TRINARY_EXPECTED])
    bilevel = np.array([[0, 255, 255, 0]], dtype=np.uint8)
    m = read_map(png(bilevel, mode="1"), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [[1.0, 0.0, 0.0, 1.0]])


def test_detection_ignores_yaml_image_name():
    """The YAML says map.pgm but the bytes are a PNG: content decides."""
    m = read_map(png(grey_row(TRINARY_VALUES)), ros_yaml())
    np.testing.assert_array_equal(m.occupancy, [TRINARY_EXPECTED])


def nav2_reference_cell(pixel: tuple[int, ...], has_alpha: bool, maxval: int, p) -> int:
    """A literal per-pixel transcription of nav2's loadMapFromFile loop."""
    *colour, alpha = pixel if has_alpha else (*pixel, maxval)
    channels = list(colour) if len(colour) == 3 else [colour[0]] * 3
    if p["mode"] == "trinary" and has_alpha:
        channels.append(alpha)
    shade = sum(channels) / len(channels) / maxval
    occ = shade if p["negate"] else 1.0 - shade
    if p["mode"] == "trinary":
        if p["occupied"] < occ:
            return 100
        if occ < p["free"]:
            return 0
        return -1
    if p["mode"] == "scale":
        if alpha != maxval:
            return -1
        if p["occupied"] < occ:
            return 100
        if occ < p["free"]:
            return 0
        return int(round((occ - p["free"]) / (p["occupied"] - p["free"]) * 100.0))
    occ_percent = math.floor(shade * 255 + 0.5)
    return occ_percent if 0 <= occ_percent <= 100 else -1


@settings(max_examples=60, deadline=None)
@given(
    mode=st.sampled_from(["trinary", "scale", "raw"]),
    negate=st.booleans(),
    channels=st.sampled_from(["L", "LA", "RGB", "RGBA"]),
    thresholds=st.tuples(
        st.floats(0.0, 1.0, allow_nan=False), st.floats(0.0, 1.0, allow_nan=False)
    ).filter(lambda t: abs(t[0] - t[1]) > 1e-3),
    seed=st.integers(0, 2**32 - 1),
)
def test_matches_per_pixel_nav2_reference(mode, negate, channels, thresholds, seed):
    free, occupied = sorted(thresholds)
    depth = {"L": 1, "LA": 2, "RGB": 3, "RGBA": 4}[channels]
    rng = np.random.default_rng(seed)
    pixels = rng.integers(0, 256, size=(5, 7, depth), dtype=np.uint8)
    if "A" in channels:
        pixels[..., -1][rng.random((5, 7)) < 0.5] = 255
    data = png(pixels[..., 0] if depth == 1 else pixels)
    p = {"mode": mode, "negate": negate, "free": free, "occupied": occupied}
    yaml_text = ros_yaml(mode=mode, negate=int(negate), free=free, occupied=occupied)
    got = read_map(data, yaml_text).occupancy
    has_alpha = "A" in channels
    expected = np.empty((5, 7))
    for r in range(5):
        for c in range(7):
            v = nav2_reference_cell(tuple(int(x) for x in pixels[r, c]), has_alpha, 255, p)
            expected[r, c] = U if v == -1 else v / 100.0
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- #
# Bare images
# --------------------------------------------------------------------------- #


def test_plain_image_dark_is_occupied():
    grey = grey_row([0, 51, 255])
    for data in (pgm_p5(grey), pgm_p2(grey), png(grey)):
        m = read_map(data)
        assert m.source_format == "image"
        assert m.frame is None
        np.testing.assert_allclose(m.occupancy, [[1.0, 0.8, 0.0]])


def test_plain_image_colour_and_alpha():
    rgba = np.array([[[255, 0, 0, 255], [0, 0, 0, 128], [255, 255, 255, 255]]], dtype=np.uint8)
    m = read_map(png(rgba))
    np.testing.assert_allclose(m.occupancy, [[2 / 3, U, 0.0]])
    m = read_map(png(rgba[..., :3]))
    np.testing.assert_allclose(m.occupancy, [[2 / 3, 1.0, 0.0]])


def test_plain_image_16bit():
    m = read_map(pgm_p5(np.array([[0, 65535, 16384]]), maxval=65535))
    np.testing.assert_allclose(m.occupancy, [[1.0, 0.0, 1 - 16384 / 65535]])


def test_plain_image_keeps_orientation():
    grey = np.array([[0, 0], [255, 255], [255, 0]], dtype=np.uint8)
    np.testing.assert_array_equal(read_map(png(grey)).occupancy, [[1, 1], [0, 0], [0, 1]])


# --------------------------------------------------------------------------- #
# OccupancyGrid JSON
# --------------------------------------------------------------------------- #


def test_occupancy_grid_json_flips_rows_and_maps_unknown():
    # width 3, height 2; data starts at the origin cell (bottom row first)
    data = [0, 100, -1, 50, 0, 100]
    m = read_map(occupancy_json(3, 2, data))
    assert m.source_format == "occupancy_grid_json"
    np.testing.assert_array_equal(m.occupancy, [[0.5, 0.0, 1.0], [0.0, 1.0, U]])
    assert m.frame.resolution == pytest.approx(0.05)
    assert m.frame.origin == (-3.0, 4.0, 0.0)
    m = read_map(occupancy_json(3, 2, data), unknown=0.9)
    assert m.occupancy[1, 2] == 0.9


def test_occupancy_grid_json_yaw_from_quaternion():
    yaw = math.pi / 3
    origin = {
        "position": {"x": 1.0, "y": 2.0, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
    }
    m = read_map(occupancy_json(1, 1, [0], origin=origin))
    assert m.frame.origin[:2] == (1.0, 2.0)
    assert m.frame.origin[2] == pytest.approx(yaw)
    # w = -1 is the identity too: yaw wraps to 0
    origin["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": -1.0}
    assert read_map(occupancy_json(1, 1, [0], origin=origin)).frame.origin[2] == pytest.approx(0.0)


def test_occupancy_grid_json_round_trip_with_ros_image():
    """A nav2 OccupancyGrid of an image, as JSON, loads the same as the image itself."""
    grey = np.array([[0, 255, 205], [255, 0, 0]], dtype=np.uint8)
    from_image = read_map(pgm_p5(grey), ros_yaml(free=0.196)).occupancy
    # nav2: msg.data[width * (height - y - 1) + x] = map_cell
    cells = np.select([grey == 0, grey == 255], [100, 0], -1)
    data = cells[::-1].ravel().tolist()
    np.testing.assert_array_equal(read_map(occupancy_json(3, 2, data)).occupancy, from_image)


@pytest.mark.parametrize(
    ("payload", "fragment"),
    [
        (occupancy_json(3, 2, [0] * 5), "has 5 values but info.width x info.height"),
        (occupancy_json(2, 1, [0, 101]), "data[1] = 101 is outside -1..100"),
        (occupancy_json(2, 1, [-2, 0]), "data[0] = -2 is outside -1..100"),
        (occupancy_json(2, 1, [0, "a"]), "data[1] = 'a'"),
        (occupancy_json(2, 1, [0, 0.5]), "data[1] = 0.5"),
        (occupancy_json(0, 1, []), "'info.width' must be at least 1, got 0"),
        (
            occupancy_json(2, 1, [0, 0], resolution=-1),
            "info.resolution (metres per cell) must be in [1e-09, 1e+06], got -1",
        ),
        (b'{"data": [0]}', "missing 'info'"),
        (b'{"info": {"width": 1}, "data": [0]}', "missing 'info.height'"),
        (b'{"info": {"width": 1, "height": 1, "resolution": 1}, "data": [0]}', "info.origin"),
        (b'{"info": ', "invalid JSON at line 1"),
    ],
)
def test_occupancy_grid_json_errors(payload, fragment):
    err = error(payload)
    assert fragment in str(err)
    assert err.field == "file"


def test_occupancy_grid_json_non_planar_orientation():
    origin = {
        "position": {"x": 0.0, "y": 0.0, "z": 0.0},
        "orientation": {"x": 0.7071, "y": 0.0, "z": 0.0, "w": 0.7071},
    }
    assert "not a rotation about z" in str(error(occupancy_json(1, 1, [0], origin=origin)))


# --------------------------------------------------------------------------- #
# Moving AI .map (synthetic)
# --------------------------------------------------------------------------- #


def test_movingai_characters():
    m = read_map(movingai([".GS@", "OTW."]))
    np.testing.assert_array_equal(m.occupancy, [[0, 0, 0, 1], [1, 1, 1, 0]])
    assert m.occupancy.dtype == np.float64


def test_movingai_crlf_and_trailing_whitespace():
    text = b"type octile\r\nheight 2\r\nwidth 3\r\nmap\r\n.@.  \r\n@.@\t\r\n\r\n\r\n  \n"
    np.testing.assert_array_equal(read_map(text).occupancy, [[0, 1, 0], [1, 0, 1]])


def test_movingai_text_after_blank_line_is_ignored():
    text = movingai(["..", "@@"]) + b"\n// notes: Sturtevant 2012\n"
    np.testing.assert_array_equal(read_map(text).occupancy, [[0, 0], [1, 1]])


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (movingai(["....", "...."], height=3), "says height 3 but only 2 rows follow"),
        (movingai(["....", "....", "...."], height=2), "line 7: the header says height 2"),
        (movingai(["....", "...", "...."]), "line 6: expected 4 columns, found 3"),
        (movingai(["....", "....."]), "line 6: expected 4 columns, found 5"),
        (movingai(["....", "..x."]), "line 6 (row 1, col 2): unknown character 'x'"),
        (
            b"type octile\nheight 2\nwidth two\nmap\n..\n..\n",
            "line 3: width must be an integer of at most 18 decimal digits",
        ),
        (b"type octile\nwidth 2\nmap\n..\n", "line 3: the header has no 'height' line"),
        (b"type octile\nwidth 2\nsize 2\nmap\n..\n", "line 3: expected 'height N'"),
        (b"type hex\nheight 1\nwidth 1\nmap\n.\n", "line 1: expected 'type octile'"),
        (b"type octile\nheight 1\nwidth 1\n", "before the 'map' line"),
    ],
)
def test_movingai_errors(text, fragment):
    err = error(text)
    assert fragment in str(err)
    assert err.field == "file"


# --------------------------------------------------------------------------- #
# .npy
# --------------------------------------------------------------------------- #


def test_npy_float_bool_uint8():
    f = np.array([[0.0, 0.25], [1.0, 0.5]])
    m = read_map(npy(f))
    assert m.source_format == "npy" and m.frame is None
    np.testing.assert_array_equal(m.occupancy, f)
    np.testing.assert_array_equal(read_map(npy(f.astype(np.float32))).occupancy, f)
    b = np.array([[True, False, True]])
    np.testing.assert_array_equal(read_map(npy(b)).occupancy, [[1.0, 0.0, 1.0]])
    u = np.array([[0, 1], [1, 1]], dtype=np.uint8)
    m = read_map(npy(u))
    assert m.occupancy.dtype == np.float64
    np.testing.assert_array_equal(m.occupancy, u)
    fortran = np.asfortranarray(np.array([[0.0, 0.1, 0.2], [0.3, 0.4, 0.5]]))
    got = read_map(npy(fortran)).occupancy
    np.testing.assert_array_equal(got, fortran)
    assert got.flags.c_contiguous


@pytest.mark.parametrize(
    ("arr", "fragment"),
    [
        (np.array([[0, 255]], dtype=np.uint8), "only 0 (free) and 1 (blocked); found 255"),
        (np.array([[0.0, 1.5]]), "value 1.5 at row 0, col 1 is outside [0, 1]"),
        (np.array([[0.0, -0.1]]), "outside [0, 1]"),
        (np.array([[np.nan, 0.0]]), "non-finite value nan at row 0, col 0"),
        (np.zeros((2, 2, 2)), "expected a 2-D array"),
        (np.zeros(4), "expected a 2-D array"),
        (np.zeros((0, 3)), "has no cells"),
        (np.zeros((2, 2), dtype=complex), "dtype complex128 is not supported"),
        (np.array([["a", "b"]]), "is not supported"),
    ],
)
def test_npy_errors(arr, fragment):
    assert fragment in str(error(npy(arr)))


def test_npy_object_array_is_refused_without_pickle():
    arr = np.array([[None, 1]], dtype=object)
    assert "object arrays are not accepted" in str(error(npy(arr, allow_pickle=True)))


def test_npy_truncated():
    data = npy(np.zeros((10, 10)))
    assert ".npy data: corrupt or truncated" in str(error(data[:-10]))
    assert ".npy header" in str(error(data[:20]))


# --------------------------------------------------------------------------- #
# Bad files
# --------------------------------------------------------------------------- #


def noise_png(size: int = 64) -> bytes:
    rng = np.random.default_rng(7)
    return png(rng.integers(0, 256, size=(size, size), dtype=np.uint8))


def test_truncated_png():
    data = noise_png()
    err = error(data[: len(data) // 2])
    assert "PNG data: truncated 64x64 image" in str(err)
    assert err.field == "file"
    assert "PNG header" in str(error(data[:30]))
    assert "PNG header: truncated or missing IHDR" in str(error(data[:12]))
    # also with a YAML: the image is still the part at fault
    err = error(data[: len(data) // 2], ros_yaml())
    assert err.field == "file"


def test_corrupt_png_data():
    data = bytearray(noise_png())
    idat = data.index(b"IDAT")
    data[idat + 20 : idat + 60] = bytes(40)
    assert "PNG" in str(error(bytes(data)))


def test_pgm_maxval_300_but_8bit_data():
    data = b"P5\n4 4\n300\n" + bytes(16)
    assert "PGM header: maxval 300 but the data holds 8-bit samples" in str(error(data))


def test_pgm_maxval_255_but_16bit_data():
    data = b"P5\n4 4\n255\n" + bytes(32)
    assert "maxval 255 but the data holds 16-bit samples" in str(error(data))


def test_pgm_size_disagrees_with_data():
    err = error(b"P5\n4 4\n255\n" + bytes(15))
    assert "a 4x4 image with maxval 255 needs 16 bytes of pixels, found 15" in str(err)
    err = error(b"P5\n4 4\n255\n" + bytes(17))
    assert "needs 16 bytes of pixels, found 17" in str(err)
    err = error(b"P2\n3 2\n255\n0 1 2\n3 4\n")
    assert "a 3x2 image needs 6 samples, found 5" in str(err)


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (b"P5\n4\n", "the file ends before the height"),
        (b"P5\n4 x4\n255\n", "height must be a positive integer, found 'x4' at byte 5"),
        (b"P5\n0 4\n255\n", "has no pixels"),
        (b"P5\n2 2\n70000\n" + bytes(8), "maxval 70000 is outside 1..65535"),
        (b"P5\n2 2\n255", "the file ends after the header"),
        (b"P2\n2 1\n255\n0 256\n", "sample 256 at row 0, col 1 exceeds the header's maxval 255"),
        (b"P5\n2 1\n100\n\x00\xc8", "sample 200 at row 0, col 1 exceeds"),
        (b"P2\n2 1\n255\n0 x\n", "plain (P2) samples must be decimal integers"),
        (b"P6\n1 1\n255\n\x00\x00\x00", "PPM (P6) is not supported"),
    ],
)
def test_pgm_header_errors(data, fragment):
    assert fragment in str(error(data))


def test_pgm_comments_in_header():
    data = b"P5\n# a comment\n2 # width done\n1\n# maxval next\n255\n\x00\xff"
    np.testing.assert_array_equal(read_map(data).occupancy, [[1.0, 0.0]])


@pytest.mark.parametrize(
    ("yaml_text", "fragment"),
    [
        (ros_yaml(drop=("image",)), "missing required key 'image'"),
        (ros_yaml(drop=("resolution",)), "missing required key 'resolution'"),
        (ros_yaml(drop=("origin",)), "missing required key 'origin'"),
        (ros_yaml(drop=("occupied_thresh",)), "missing required key 'occupied_thresh'"),
        (ros_yaml(drop=("free_thresh",)), "missing required key 'free_thresh'"),
        (ros_yaml(free=0.7, occupied=0.3), "thresholds out of order: free_thresh (0.7)"),
        (ros_yaml(free=0.5, occupied=0.5), "must be smaller than occupied_thresh"),
        (ros_yaml(occupied=1.5), "'occupied_thresh' must be in [0, 1], got 1.5"),
        (ros_yaml(free=-0.1), "'free_thresh' must be in [0, 1], got -0.1"),
        (ros_yaml(mode="bogus"), "unsupported mode 'bogus'"),
        (ros_yaml(resolution=0), "resolution (metres per cell) must be in [1e-09, 1e+06], got 0"),
        (
            ros_yaml(origin="[1, 2]"),
            "origin must be a list of 3 numbers [x, y, yaw], got a list of 2 items",
        ),
        (
            ros_yaml().replace(b"resolution: 0.1", b"resolution: fast"),
            "must be a decimal number, got 'fast'",
        ),
        (
            ros_yaml().replace(b"negate: 0", b"negate: maybe"),
            "'negate' (0/1 or true/false) must be an integer, got 'maybe'",
        ),
        (b"image: [unclosed\n", "map YAML: cannot parse at line"),
        (b"- just\n- a list\n", "expected a mapping"),
        (b"", "expected a mapping"),
    ],
)
def test_yaml_errors(yaml_text, fragment):
    err = error(pgm_p5(grey_row([0, 255])), yaml_text)
    assert fragment in str(err)
    assert err.field == "yaml"


def test_yaml_numbers_as_yaml_cpp_reads_them():
    """PyYAML leaves 1e-05 and quoted numbers as strings; nav2's yaml-cpp reads them."""
    yaml_text = (
        b"image: m.png\nresolution: '0.1'\norigin: [1e+00, -2, 0]\nnegate: '0'\n"
        b"occupied_thresh: 0.65\nfree_thresh: 25e-2\n"
    )
    m = read_map(pgm_p5(grey_row(TRINARY_VALUES)), yaml_text)
    np.testing.assert_array_equal(m.occupancy, [TRINARY_EXPECTED])
    assert m.frame.resolution == 0.1 and m.frame.origin == (1.0, -2.0, 0.0)


def test_yaml_without_negate_defaults_to_zero():
    m = read_map(pgm_p5(grey_row(TRINARY_VALUES)), ros_yaml(drop=("negate",)))
    np.testing.assert_array_equal(m.occupancy, [TRINARY_EXPECTED])


def test_yaml_with_non_image_file():
    err = error(movingai([".."]), ros_yaml())
    assert "must be its PGM or PNG image" in str(err)
    assert err.field == "file"


def test_random_bytes():
    rng = np.random.default_rng(1234)
    data = rng.integers(0, 256, size=300, dtype=np.uint8).tobytes()
    assert data[:1] not in (b"P", b"{", b"\x89", b"\x93", b"t")
    err = error(data)
    assert "unrecognised map format" in str(err)
    assert err.field == "file"


def test_empty_bytes():
    assert "unrecognised map format: the file is empty" in str(error(b""))
    assert "unrecognised map format" in str(error(b"  \n\t"))


def test_a_ros_yaml_given_as_the_map_says_so():
    err = error((DATA / "turtlebot3_map.yaml").read_bytes())
    assert "the file is a ROS map_server YAML" in str(err)
    assert "'turtlebot3_map.pgm'" in str(err)
    assert err.field == "file"
    assert "unrecognised map format" in str(error(b"image: a.pgm\nnot: a map yaml\n"))


def test_text_that_is_no_map():
    assert "unrecognised map format" in str(error(b"hello, world\n"))


# --------------------------------------------------------------------------- #
# max_cells, unknown
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("data", "sizes"),
    [
        (pgm_p5(np.zeros((20, 30), dtype=np.uint8)), "30x20 = 600 cells"),
        (pgm_p2(np.zeros((20, 30), dtype=np.uint8)), "30x20 = 600 cells"),
        (png(np.zeros((20, 30), dtype=np.uint8)), "30x20 = 600 cells"),
        (occupancy_json(30, 20, [0] * 600), "30x20 = 600 cells"),
        (movingai(["." * 30] * 20), "30x20 = 600 cells"),
        (npy(np.zeros((20, 30))), "30x20 = 600 cells"),
    ],
)
def test_max_cells(data, sizes):
    with pytest.raises(MapTooLargeError) as exc_info:
        read_map(data, max_cells=599)
    err = exc_info.value
    assert isinstance(err, MapFileError)
    assert sizes in str(err) and "over the limit of 599 cells" in str(err)
    assert (err.height, err.width, err.max_cells) == (20, 30, 599)
    assert read_map(data, max_cells=600).occupancy.shape == (20, 30)


def test_max_cells_is_checked_before_decoding():
    # The pixels are missing or garbage: only the header was looked at.
    assert isinstance(error(b"P5\n100000 100000\n255\n\x00", max_cells=10**6), MapTooLargeError)
    ihdr = b"\x00\x00\x00\rIHDR" + (100000).to_bytes(4, "big") * 2 + b"\x08\x00\x00\x00\x00"
    huge_png = b"\x89PNG\r\n\x1a\n" + ihdr + b"garbage"
    err = error(huge_png, max_cells=10**6)
    assert isinstance(err, MapTooLargeError) and "100000x100000" in str(err)
    err = error(huge_png, ros_yaml(), max_cells=10**6)
    assert isinstance(err, MapTooLargeError)
    text = b"type octile\nheight 5000\nwidth 5000\nmap\n..\n"
    assert isinstance(error(text, max_cells=10**6), MapTooLargeError)


@pytest.mark.parametrize("bad", [-0.1, 1.1, float("nan")])
def test_unknown_must_be_a_probability(bad):
    with pytest.raises(ValueError, match=r"unknown must be (in \[0, 1\]|finite)") as exc_info:
        read_map(pgm_p5(grey_row([0])), unknown=bad)
    assert not isinstance(exc_info.value, MapFileError)


def test_bad_max_cells_argument():
    with pytest.raises(ValueError, match="max_cells"):
        read_map(pgm_p5(grey_row([0])), max_cells=0)


def test_parsing_holds_few_copies():
    """Peak memory while reading stays near one float64 grid (plus small masks)."""
    pixels = np.random.default_rng(3).integers(0, 256, size=(1000, 1500), dtype=np.uint8)
    grid_bytes = pixels.size * 8
    for data, yaml_text in (
        (pgm_p5(pixels), ros_yaml()),
        (pgm_p5(pixels), ros_yaml(mode="scale")),
        (png(pixels), ros_yaml()),
        (pgm_p5(pixels), None),
    ):
        tracemalloc.start()
        try:
            m = read_map(data, yaml_text)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert m.occupancy.shape == pixels.shape
        assert peak < 1.6 * grid_bytes, (peak, grid_bytes)


def test_loaded_map_is_frozen():
    m = read_map(pgm_p5(grey_row([0])))
    with pytest.raises(AttributeError):
        m.frame = None  # type: ignore[misc]
