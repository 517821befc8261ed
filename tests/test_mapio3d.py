"""mapio's 3-D voxel maps: the sparse VoxelMap, the .3dmap and OctoMap readers, hostile files.

The OctoMap files in tests/data were written by the OctoMap binding
(tools/make_octomaps.py), and octomaps.json holds what the binding reads
back from them; these tests need neither the binding nor the benchmark maps.
"""

from __future__ import annotations

import json
import re
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapio import (
    DEFAULT_MAX_BLOCKS,
    DEFAULT_MAX_VOXELS,
    InvalidValueError,
    MapFileError,
    VoxelFrame,
    VoxelMap,
    VoxelMapTooLargeError,
    is_voxel_map,
    read_map,
    read_voxel_map,
)
from mapio.octomap import (
    BT_FREE_PROBABILITY,
    BT_MAGIC,
    BT_OCCUPIED_PROBABILITY,
    KEY_ORIGIN,
    OT_MAGIC,
    probability_from_log_odds,
)
from mapio.voxels import MAX_AXIS_VOXELS, disjoint_blocks, morton_codes

DATA = Path(__file__).resolve().parent / "data"
SMALL_3DMAP = (DATA / "small.3dmap").read_bytes()
OCTOMAP_FILES = ("room.ot", "room.bt", "room_color.ot")
OCTOMAP_TRUTH = json.loads((DATA / "octomaps.json").read_text())
LIMITS = {"max_voxels": DEFAULT_MAX_VOXELS, "max_blocks": DEFAULT_MAX_BLOCKS}


def read(data: bytes, **kw) -> VoxelMap:
    return read_voxel_map(data, **{**LIMITS, **kw})


def refused(data: bytes, **kw) -> MapFileError:
    """The error reading ``data`` raises: a MapFileError about the file, its reason short."""
    with pytest.raises(MapFileError) as exc_info:
        read(data, **kw)
    err = exc_info.value
    assert err.field == "file"
    assert 10 < len(err.reason) < 320
    return err


def voxel_map(shape, blocks, probabilities, default=0.0) -> VoxelMap:
    return VoxelMap(
        shape=shape,
        blocks=np.array(blocks, dtype=np.int64).reshape(-1, 4),
        probabilities=np.array(probabilities, dtype=np.float64),
        default=default,
        frame=None,
        source_format="movingai3d",
    )


# --------------------------------------------------------------------------- #
# VoxelFrame
# --------------------------------------------------------------------------- #


def test_voxel_frame_centres_and_points():
    frame = VoxelFrame.checked(0.25, (-1.0, 2.0, -0.5), (4, 3, 2), "file")
    assert frame.voxel_centre(0, 0, 0) == pytest.approx((-0.875, 2.125, -0.375))
    assert frame.extent == pytest.approx((-1.0, 0.0, 2.0, 2.75, -0.5, 0.0))
    for i in range(4):
        for j in range(3):
            for k in range(2):
                assert frame.to_voxel(*frame.voxel_centre(i, j, k)) == (i, j, k)
    assert frame.to_voxel(-1.0, 2.0, -0.5) == (0, 0, 0)  # a voxel owns its lower faces
    for outside in [
        (0.0, 2.1, -0.4),
        (-1.001, 2.1, -0.4),
        (-0.9, 2.75, -0.4),
        (float("nan"), 2.1, 0),
    ]:
        assert frame.to_voxel(*outside) is None


@pytest.mark.parametrize(
    ("resolution", "origin", "shape", "fragment"),
    [
        (0.0, (0, 0, 0), (1, 1, 1), "resolution (metres per voxel) must be in"),
        (-0.1, (0, 0, 0), (1, 1, 1), "resolution (metres per voxel) must be in"),
        (float("nan"), (0, 0, 0), (1, 1, 1), "must be finite"),
        (1e300, (0, 0, 0), (1, 1, 1), "resolution (metres per voxel) must be in"),
        (True, (0, 0, 0), (1, 1, 1), "must be a number"),
        (0.1, (0, 0), (1, 1, 1), "origin must be 3 numbers"),
        (0.1, (0, float("inf"), 0), (1, 1, 1), "origin y must be finite"),
        (0.1, (0, 0, 2e9), (1, 1, 1), "origin z must be in"),
        (0.1, (0, 0, 0), (1, 0, 1), "shape Y must be in"),
        (0.1, (0, 0, 0), (1, 1, MAX_AXIS_VOXELS + 1), "shape Z must be in"),
    ],
)
def test_voxel_frame_refuses_values_no_map_has(resolution, origin, shape, fragment):
    with pytest.raises(InvalidValueError, match=re.escape(fragment)) as exc_info:
        VoxelFrame.checked(resolution, origin, shape, "file")
    assert exc_info.value.field == "file"


# --------------------------------------------------------------------------- #
# VoxelMap: invariants, clipping, dense, counts, queries, merging
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("blocks", "fragment"),
    [
        ([[0, 0, 0, 1], [1, 0, 0, 0]], "disjoint"),  # a voxel inside a cube
        ([[1, 0, 0, 0], [0, 0, 0, 0]], "Morton order"),
        ([[1, 0, 0, 1]], "multiple of its side"),
        ([[4, 0, 0, 0]], "start inside the shape"),
        ([[0, 0, 0, 21]], "log2_side"),
        ([[-2, 0, 0, 1]], "block corners"),
    ],
)
def test_voxel_map_refuses_broken_blocks(blocks, fragment):
    with pytest.raises(ValueError, match=fragment):
        voxel_map((4, 4, 4), blocks, [1.0] * len(blocks))


def test_voxel_map_refuses_bad_values_and_freezes_its_arrays():
    with pytest.raises(ValueError, match="probabilities"):
        voxel_map((2, 2, 2), [[0, 0, 0, 0]], [1.5])
    with pytest.raises(ValueError, match="default"):
        voxel_map((2, 2, 2), [[0, 0, 0, 0]], [1.0], default=float("nan"))
    with pytest.raises(ValueError, match="int64"):
        VoxelMap((2, 2, 2), np.zeros((1, 4), np.int32), np.ones(1), 0.0, None, "movingai3d")
    with pytest.raises(ValueError, match="source_format"):
        VoxelMap((2, 2, 2), np.zeros((0, 4), np.int64), np.ones(0), 0.0, None, "dxf")
    m = voxel_map((2, 2, 2), [[0, 0, 0, 0]], [1.0], default=0)
    assert m.default == 0.0 and isinstance(m.default, float)
    with pytest.raises(ValueError):
        m.blocks[0, 0] = 1


def test_blocks_reaching_past_the_far_faces_are_clipped():
    # A cube of side 4 at (0, 0, 0) in a 3 x 2 x 5 box: only 3 x 2 x 4 of it is in the map.
    m = voxel_map((3, 2, 5), [[0, 0, 0, 2], [0, 0, 4, 0]], [0.9, 0.2], default=0.5)
    dense = m.dense(max_voxels=100)
    assert dense.shape == (3, 2, 5)
    assert (dense[:, :, :4] == 0.9).all()
    assert dense[0, 0, 4] == 0.2
    assert (dense[1:, :, 4] == 0.5).all() and dense[0, 1, 4] == 0.5
    assert m.count_voxels() == (24, 25, 30)  # blocked, in blocks, total
    assert m.count_voxels(occupied_above=0.1) == (30, 25, 30)  # unknown voxels count too
    assert voxel_map((2, 2, 2), [], [], default=0.7).count_voxels() == (8, 0, 8)


def test_dense_refuses_big_boxes_before_allocating():
    m = voxel_map((1000, 1000, 1000), [[0, 0, 0, 0]], [1.0])
    tracemalloc.start()
    try:
        with pytest.raises(VoxelMapTooLargeError) as exc_info:
            m.dense(max_voxels=10**6)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    err = exc_info.value
    assert (err.limit, err.count, err.maximum, err.shape) == ("max_voxels", 10**9, 10**6, m.shape)
    assert err.field == "file" and "1000x1000x1000 = 1000000000 voxels" in err.reason
    assert peak < 100_000


def test_morton_codes_follow_octomap_child_order():
    corners = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 5, 6], [2**20 - 1] * 3])
    assert morton_codes(corners).tolist() == [1, 2, 4, 0b110_101_011, 2**60 - 1]


@st.composite
def cube_lists(draw, max_side: int = 9):
    """A box and aligned cubes in it that may repeat and nest, with their probabilities."""
    shape = tuple(draw(st.integers(1, max_side)) for _ in range(3))
    count = draw(st.integers(0, 25))
    blocks, probabilities = [], []
    for _ in range(count):
        log2_side = draw(st.integers(0, 3))
        side = 1 << log2_side
        corner = [side * draw(st.integers(0, (size - 1) // side)) for size in shape]
        blocks.append(corner + [log2_side])
        probabilities.append(draw(st.sampled_from([0.0, 0.25, 0.5, 1.0])))
    return shape, np.array(blocks, dtype=np.int64).reshape(-1, 4), np.array(probabilities)


def painted(shape, blocks, probabilities, default):
    """The reference: cubes painted coarsest first, equal cubes lowest p first."""
    dense = np.full(shape, default)
    for index in np.lexsort((probabilities, -blocks[:, 3])):
        x, y, z, log2_side = blocks[index]
        side = 1 << log2_side
        dense[x : x + side, y : y + side, z : z + side] = probabilities[index]
    return dense


@settings(max_examples=150, deadline=None)
@given(cube_lists(), st.sampled_from([0.0, 0.5]))
def test_disjoint_blocks_keep_the_finest_knowledge(cubes, default):
    shape, blocks, probabilities = cubes
    disjoint, p = disjoint_blocks(blocks, probabilities, shape)
    m = VoxelMap(shape, disjoint, p, default, None, "movingai3d")  # checks disjointness
    expected = painted(shape, blocks, probabilities, default)
    np.testing.assert_array_equal(m.dense(max_voxels=1000), expected)
    merged = m.merged()
    assert len(merged.blocks) <= len(m.blocks)
    np.testing.assert_array_equal(merged.dense(max_voxels=1000), expected)
    voxels = np.argwhere(np.ones(shape, dtype=bool))
    np.testing.assert_array_equal(m.probability_at(voxels), expected.ravel())
    counts = m.count_voxels()
    assert counts.total == int(np.prod(shape))
    assert counts.blocked == int((expected > 0.5).sum())


@settings(max_examples=150, deadline=None)
@given(cube_lists(), st.sampled_from([0.0, 0.25, 0.5]), st.integers(0, 4))
def test_mixed_tiles_are_the_tiles_of_the_dense_box_holding_two_values(cubes, default, log2):
    shape, blocks, probabilities = cubes
    m = VoxelMap(shape, *disjoint_blocks(blocks, probabilities, shape), default, None, "movingai3d")
    dense, side = m.dense(max_voxels=1000), 1 << log2
    mixed = 0
    for corner in np.ndindex(*(-(-n // side) for n in shape)):
        x, y, z = (side * i for i in corner)
        mixed += len(np.unique(dense[x : x + side, y : y + side, z : z + side])) > 1
    assert m.mixed_tiles(log2) == (mixed, int(np.prod([-(-n // side) for n in shape])))
    assert m.merged().mixed_tiles(log2) == m.mixed_tiles(log2)


def test_mixed_tiles_of_the_small_3dmap():
    m = read(SMALL_3DMAP)  # 13 blocked voxels in a 6 x 5 x 4 box
    assert m.mixed_tiles(0) == (0, 120)  # a voxel holds one value
    # Six tiles of 2^3 hold blocked voxels; the octant at (2, 2, 0) is blocked whole. The
    # tile at (4, 4, 2), cut to 2 x 1 x 2 by the box, holds one blocked voxel of four.
    assert m.mixed_tiles(1) == (5, 3 * 3 * 2)
    assert m.mixed_tiles(5) == (1, 1)
    with pytest.raises(ValueError, match="log2_side"):
        m.mixed_tiles(-1)


def test_merging_makes_one_cube_of_a_full_octant_and_keeps_the_rest():
    m = read(SMALL_3DMAP).merged()
    assert [2, 2, 0, 1] in m.blocks.tolist()
    assert len(m.blocks) == 13 - 8 + 1
    np.testing.assert_array_equal(m.dense(1000), read(SMALL_3DMAP).dense(1000))


def test_probability_at_refuses_voxels_outside():
    m = voxel_map((2, 2, 2), [[0, 0, 0, 0]], [1.0])
    with pytest.raises(ValueError):
        m.probability_at([[2, 0, 0]])
    assert voxel_map((2, 2, 2), [], [], 0.5).probability_at([[1, 1, 1]]).tolist() == [0.5]


# --------------------------------------------------------------------------- #
# Moving AI .3dmap
# --------------------------------------------------------------------------- #


def reference_3dmap(text: bytes) -> np.ndarray:
    """The dense blocked/free grid of a .3dmap, read the simple way."""
    lines = text.decode().splitlines()
    _, X, Y, Z = lines[0].split()
    grid = np.zeros((int(X), int(Y), int(Z)))
    for line in lines[1:]:
        if line.strip():
            x, y, z = (int(word) for word in line.split())
            grid[x, y, z] = 1.0
    return grid


def test_small_3dmap_matches_the_reference():
    m = read(SMALL_3DMAP)
    assert (m.shape, m.default, m.frame, m.source_format) == ((6, 5, 4), 0.0, None, "movingai3d")
    np.testing.assert_array_equal(m.dense(max_voxels=1000), reference_3dmap(SMALL_3DMAP))
    # 14 voxel lines, '3 3 1' twice: one block per distinct voxel, side 1, p 1.
    assert len(m.blocks) == 13 and (m.blocks[:, 3] == 0).all() and (m.probabilities == 1).all()
    assert m.count_voxels() == (13, 13, 120)
    codes = morton_codes(m.blocks[:, :3])
    assert (np.diff(codes) > 0).all()


@st.composite
def movingai3d_texts(draw):
    shape = tuple(draw(st.integers(1, 7)) for _ in range(3))
    voxels = draw(st.lists(st.tuples(*(st.integers(0, size - 1) for size in shape)), max_size=40))
    space = st.sampled_from([" ", "  ", "\t", " \t "])
    lines = [f"voxel{draw(space)}{shape[0]} {shape[1]}{draw(space)}{shape[2]}"]
    for voxel in voxels:
        lines.append(
            draw(space).join(str(v) for v in voxel) + draw(st.sampled_from(["", " ", "\r"]))
        )
        if draw(st.integers(0, 9)) == 0:
            lines.append(draw(st.sampled_from(["", " ", "\r"])))
    ending = draw(st.sampled_from(["", "\n", "\n\n", "\r\n"]))
    return ("\n".join(lines) + ending).encode()


@settings(max_examples=200, deadline=None)
@given(movingai3d_texts())
def test_3dmap_parser_matches_the_reference(text):
    m = read(text)
    expected = reference_3dmap(text)
    np.testing.assert_array_equal(m.dense(max_voxels=1000), expected)
    assert len(m.blocks) == int(expected.sum())


def test_3dmap_with_a_byte_order_mark_and_leading_blank_lines():
    m = read(b"\xef\xbb\xbf\n\n  voxel 2 2 2\r\n1 1 1\r\n")
    assert m.blocks.tolist() == [[1, 1, 1, 0]]
    err = refused(b"\n\nvoxel 2 2 2\n1 1 3\n")
    assert err.reason.startswith("line 4: z must be in [0, 1], got 3")


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        (b"voxel 2 2\n", "line 1: expected 'voxel X Y Z', found 'voxel 2 2'"),
        (b"voxel 2 2 0\n", "line 1: Z must be in [1, 1048576], got 0"),
        (b"voxel 2 -2 2\n", "line 1: Y must be in [1, 1048576], got -2"),
        (b"voxel 2 2 2000000\n", "line 1: Z must be in [1, 1048576], got 2000000"),
        (b"voxel 2 2 2.5\n", "line 1: Z must be an integer of at most 18 decimal digits"),
        (b"voxel 4 4 4\n1 2 3\n1 2 4\n", "line 3: z must be in [0, 3], got 4"),
        (b"voxel 4 4 4\n1 2 3\n4 0 0\n", "line 3: x must be in [0, 3], got 4"),
        (b"voxel 4 4 4\n1 2\n", "line 2: expected a voxel 'x y z' (3 numbers), found 2 words"),
        (b"voxel 4 4 4\n1 2 3 0\n", "line 2: expected a voxel 'x y z' (3 numbers), found 4 words"),
        (b"voxel 4 4 4\n1 -2 3\n", "line 2: y must be in [0, 3], got -2"),
        (b"voxel 4 4 4\n1 +2 3\n", "line 2: coordinates are unsigned decimal integers"),
        (b"voxel 4 4 4\n1 2 3\n0 0 x\n", "line 3: z must be an integer of at most 18"),
        (b"voxel 4 4 4\n1 2 3\n0 0 \xd9\xa3\n", "line 3: z must be an integer of at most 18"),
        (b"voxel 4 4 4\n1 2 3\n\n0 0 1e1\n", "line 4: z must be an integer of at most 18"),
        (b"voxel 4 4 4\n0 0 " + b"9" * 19 + b"\n", "line 2: z must be an integer of at most 18"),
        (b"voxel 4 4 4\n0 0 " + b"9" * 5000 + b"\n", "line 2: z must be an integer of at most 18"),
        (b"voxel " + b"9" * 5000 + b" 1 1\n", "line 1: X must be an integer of at most 18"),
        (b"voxel 4 4 4\n9 0 0\n1 2 x\n", "line 2: x must be in [0, 3], got 9"),  # the first
    ],
)
def test_3dmap_errors_name_the_line(text, reason):
    err = refused(text)
    assert err.reason.startswith(reason), err.reason
    assert not isinstance(err, VoxelMapTooLargeError)


def test_a_3dmap_box_past_max_voxels_is_refused_from_its_first_line():
    huge = b"voxel 100000 100000 100000\n" + b"1 2 3\n" * 10_000
    tracemalloc.start()
    try:
        with pytest.raises(VoxelMapTooLargeError) as exc_info:
            read(huge)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    err = exc_info.value
    assert (err.limit, err.count, err.shape) == ("max_voxels", 10**15, (100000,) * 3)
    assert err.field == "file" and peak < 100_000
    # Without a box limit the same header reads: nothing is allocated per box voxel.
    tracemalloc.start()
    try:
        m = read(huge, max_voxels=None)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert m.shape == (100000,) * 3 and m.blocks.tolist() == [[1, 2, 3, 0]]
    assert m.count_voxels() == (1, 1, 10**15)
    assert peak < 100 * len(huge)


def test_3dmap_lines_past_max_blocks_are_refused_before_parsing():
    text = b"voxel 9 9 9\n" + b"x\n" * 50  # garbage, never parsed
    err = refused(text, max_blocks=49)
    assert isinstance(err, VoxelMapTooLargeError)
    assert (err.limit, err.count, err.maximum) == ("max_blocks", 50, 49)
    assert "holds 50 lines after its header" in err.reason
    assert read(b"voxel 9 9 9\n1 1 1\n2 2 2", max_blocks=2).blocks.shape == (2, 4)


def test_an_a1_sized_3dmap_allocates_nothing_of_its_box():
    """896 x 390 x 255 voxels (89 M) of which 123,236 are listed, as in Moving AI's A1.3dmap."""
    shape, lines = (896, 390, 255), 123_236
    rng = np.random.default_rng(1)
    voxels = np.column_stack([rng.integers(0, size, lines) for size in shape])
    text = ("voxel 896 390 255\n" + "".join(f"{x} {y} {z}\n" for x, y, z in voxels)).encode()
    tracemalloc.start()
    try:
        m = read(text)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    box_voxels = 896 * 390 * 255
    distinct = len(np.unique(voxels, axis=0))
    assert m.shape == shape and len(m.blocks) == distinct
    assert m.blocks.nbytes + m.probabilities.nbytes == 40 * distinct
    # Under half a byte per box voxel: no array with an item per box voxel was made.
    assert peak < box_voxels // 2
    assert peak < 250 * lines  # what the reader's memory follows: the lines


# --------------------------------------------------------------------------- #
# OctoMap .ot / .bt, against what the OctoMap binding reads from the same files
# --------------------------------------------------------------------------- #


def octomap_file(name: str) -> VoxelMap:
    return read((DATA / name).read_bytes(), unknown=0.5)


def leaves_in_metres(m: VoxelMap) -> np.ndarray:
    """Rows ``[x, y, z, size, p]``: each block's centre and edge in metres, sorted."""
    side = (1 << m.blocks[:, 3]).astype(np.float64)
    centre = np.asarray(m.frame.origin) + (m.blocks[:, :3] + side[:, None] / 2) * m.frame.resolution
    rows = np.column_stack((centre, side * m.frame.resolution, m.probabilities))
    return rows[np.lexsort(rows[:, ::-1].T)]


@pytest.mark.parametrize("name", OCTOMAP_FILES)
def test_octomap_leaves_match_the_binding(name):
    truth = OCTOMAP_TRUTH[name]
    m = octomap_file(name)
    assert m.source_format == ("octomap_bt" if name.endswith(".bt") else "octomap_ot")
    assert m.frame.resolution == truth["resolution"]
    assert m.default == 0.5
    header_size = int((DATA / name).read_bytes().split(b"\nsize ")[1].split(b"\n")[0])
    assert header_size == truth["size"]  # and reading checked the stream holds that many nodes
    expected = np.array(truth["leaves"])
    assert len(m.blocks) == len(expected)
    expected = expected[np.lexsort(expected[:, ::-1].T)]
    np.testing.assert_allclose(leaves_in_metres(m), expected, atol=2e-5)


@pytest.mark.parametrize("name", OCTOMAP_FILES)
def test_octomap_probes_match_the_binding(name):
    m = octomap_file(name)
    known = 0
    for x, y, z, p in OCTOMAP_TRUTH[name]["probes"]:
        voxel = m.frame.to_voxel(x, y, z)
        if voxel is None:
            assert p is None  # outside the leaves' box OctoMap knows nothing either
            continue
        ours = float(m.probability_at([voxel])[0])
        assert ours == pytest.approx(0.5 if p is None else p, abs=1e-6)
        known += p is not None
    assert known >= 2


def test_octomap_keys_and_frame():
    """Key 32768 starts at the origin: a leaf's key is its voxel plus the box's offset."""
    m = octomap_file("room.ot")
    offset = np.round(np.asarray(m.frame.origin) / m.frame.resolution).astype(int) + KEY_ORIGIN
    largest = 1 << int(m.blocks[:, 3].max())
    assert (offset % largest == 0).all()  # so every leaf stays aligned in the box
    keys = m.blocks[:, :3] + offset
    side = 1 << m.blocks[:, 3]
    assert (keys % side[:, None] == 0).all()
    assert tuple((m.blocks[:, :3] + side[:, None]).max(axis=0)) == m.shape  # no block reaches past
    assert (m.blocks[:, :3].min(axis=0) < largest).all()  # less than a side of padding below


def test_bt_leaves_have_octomaps_max_likelihood_probabilities():
    m = octomap_file("room.bt")
    assert set(m.probabilities.tolist()) == {BT_FREE_PROBABILITY, BT_OCCUPIED_PROBABILITY}
    ot = octomap_file("room.ot")
    # The .bt of the same tree: the same leaves, occupied where the .ot's p >= 0.5.
    np.testing.assert_array_equal(m.blocks, ot.blocks)
    assert ((m.probabilities > 0.5) == (ot.probabilities >= 0.5)).all()


def test_probability_from_log_odds_is_octomaps_formula_without_overflow():
    log_odds = np.array([-3.5e38, -40.0, -2.0, 0.0, 0.85, 40.0, 3.5e38])
    p = probability_from_log_odds(log_odds)
    assert np.isfinite(p).all()
    with np.errstate(over="ignore"):
        np.testing.assert_allclose(p, 1 - 1 / (1 + np.exp(log_odds)), atol=1e-15)


# Crafted files, written as OctoMap writes them, for the hostile cases.


def octree(
    nodes: bytes,
    size: int | bytes | None = None,
    res: bytes = b"0.1",
    tree_id: bytes = b"OcTree",
    magic: bytes = OT_MAGIC,
    node_bytes: int = 5,
) -> bytes:
    size = len(nodes) // node_bytes if size is None else size
    return (
        magic
        + b"\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n"
        + b"id "
        + tree_id
        + b"\nsize "
        + (size if isinstance(size, bytes) else str(size).encode())
        + b"\nres "
        + res
        + b"\ndata\n"
        + nodes
    )


def ot_node(log_odds: float, children: int) -> bytes:
    return struct.pack("<fB", log_odds, children)


def bt_node(codes: dict[int, int]) -> bytes:
    """An inner node's 2 bytes: child octant -> code (1 free, 2 occupied, 3 inner)."""
    return struct.pack("<H", sum(code << (2 * octant) for octant, code in codes.items()))


TWO_LEAVES_OT = ot_node(1.0, 0b1000_0001) + ot_node(2.0, 0) + ot_node(-1.0, 0)
CHAIN_17_OT = ot_node(0.0, 1) * 17 + ot_node(1.0, 0)  # a leaf at depth 17
CHAIN_16_BT = bt_node({0: 3}) * 16 + bt_node({0: 2})  # an inner node at depth 16


def test_crafted_trees_read():
    m = read(octree(TWO_LEAVES_OT), max_voxels=None)
    # The root's children 0 and 7 are leaves of side 2**15 keys: the whole key space.
    assert m.shape == (65536,) * 3 and m.blocks.tolist() == [[0, 0, 0, 15], [32768] * 3 + [15]]
    assert m.frame.origin == pytest.approx((-3276.8,) * 3)
    assert m.probabilities == pytest.approx(probability_from_log_odds(np.array([2.0, -1.0])))
    chain = read(octree(ot_node(0.0, 1) * 16 + ot_node(1.0, 0)))  # a leaf at depth 16
    assert chain.shape == (1, 1, 1) and chain.frame.origin == pytest.approx((-3276.8,) * 3)
    bt = read(
        octree(bt_node({7: 3}) + bt_node({0: 1, 7: 2}), size=4, magic=BT_MAGIC), max_voxels=None
    )
    assert bt.blocks.tolist() == [[0, 0, 0, 14], [16384] * 3 + [14]]
    assert bt.probabilities.tolist() == [BT_FREE_PROBABILITY, BT_OCCUPIED_PROBABILITY]
    legacy = read(octree(TWO_LEAVES_OT, tree_id=b"1"), max_voxels=None)  # a deprecated id
    assert legacy.source_format == "octomap_ot"


NAN_NODE = struct.pack("<f", float("nan"))
INF_NODE = struct.pack("<f", float("inf"))


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (octree(TWO_LEAVES_OT).replace(b"id OcTree\n", b""), "'data' comes before any 'id' line"),
        (octree(TWO_LEAVES_OT, tree_id=b"CountingOcTree"), "tree type 'CountingOcTree' is not"),
        (octree(TWO_LEAVES_OT, size=b"9" * 5000), "size must be an integer of at most 18"),
        (octree(TWO_LEAVES_OT, size=2**32), "size must be in [0, 4294967295]"),
        (octree(TWO_LEAVES_OT, size=-3), "size must be in [0, 4294967295], got -3"),
        (octree(TWO_LEAVES_OT, size=10**9), "more nodes than its bytes can hold"),
        (octree(TWO_LEAVES_OT, size=2), "the tree ends after 3 nodes"),
        (octree(TWO_LEAVES_OT, res=b"-0.1"), "res (metres per voxel) must be in [1e-09, 1e+06]"),
        (octree(TWO_LEAVES_OT, res=b"0"), "res (metres per voxel) must be in"),
        (octree(TWO_LEAVES_OT, res=b"1e300"), "res (metres per voxel) must be in"),
        (octree(TWO_LEAVES_OT, res=b"nan"), "res (metres per voxel) must be finite"),
        (octree(TWO_LEAVES_OT, res=b"1" * 5000), "res (metres per voxel) must be a decimal"),
        (octree(TWO_LEAVES_OT, res=b"999999"), "corner is too far out: origin x must be in"),
        (octree(TWO_LEAVES_OT).replace(b"res 0.1", b"res 0.1 0.2"), "expected 'res VALUE'"),
        (octree(TWO_LEAVES_OT).replace(b"size 3\n", b"size 3\nsize 3\n"), "a second 'size' line"),
        (octree(TWO_LEAVES_OT)[:-3], "more nodes than its bytes can hold"),
        (octree(TWO_LEAVES_OT + b"\0"), "1 bytes follow the tree's last node"),
        (octree(TWO_LEAVES_OT[:10], size=2), "inside the tree, 1 more announced (truncated)"),
        (octree(NAN_NODE + TWO_LEAVES_OT[4:]), "has log-odds nan, not a finite number"),
        (octree(TWO_LEAVES_OT[:5] + INF_NODE + TWO_LEAVES_OT[9:]), "log-odds inf, not a finite"),
        (octree(CHAIN_17_OT), "lies deeper than OctoMap's 16 levels"),
        (octree(ot_node(0.0, 0xFF) * 20 + ot_node(0.0, 0) * 141), "lies deeper than OctoMap's"),
        (octree(b"", size=0), "the tree is empty (size 0)"),
        (octree(b"\0" * 5, size=0), "the header's size is 0 but 5 bytes follow 'data'"),
        (octree(TWO_LEAVES_OT).split(b"data\n")[0], "the file ends (line 7) before a 'data' line"),
        (OT_MAGIC + b"\n" + b"#\n" * 40_000 + b"data\n", "no 'data' line in its first 65536 bytes"),
        (octree(CHAIN_16_BT, size=18, magic=BT_MAGIC), "lies deeper than OctoMap's 16 levels"),
        (octree(bt_node({0: 1}), size=10, magic=BT_MAGIC), "more nodes than the 2 bytes"),
        (octree(bt_node({0: 1}), size=3, magic=BT_MAGIC), "the tree holds 2 nodes"),
        (octree(bt_node({}), size=1, magic=BT_MAGIC), "the tree has no leaf, so it knows no"),
        (octree(bt_node({0: 3}) + b"\1", size=2, magic=BT_MAGIC), "(truncated)"),
        (octree(bt_node({0: 1}) * 2, size=2, magic=BT_MAGIC), "2 bytes follow the tree's last"),
        (octree(TWO_LEAVES_OT, magic=BT_MAGIC), "the tree holds"),
        (octree(b"\0" * 7, tree_id=b"ColorOcTree"), "more nodes than its bytes can hold"),
    ],
)
def test_octomap_errors_name_the_line_or_byte(data, reason):
    err = refused(data, max_voxels=None)
    assert reason in err.reason, err.reason
    assert err.reason.startswith("OctoMap ."), err.reason


def test_octomap_limits():
    data = (DATA / "room.ot").read_bytes()
    leaves = len(OCTOMAP_TRUTH["room.ot"]["leaves"])
    err = refused(data, max_blocks=leaves - 1)
    assert isinstance(err, VoxelMapTooLargeError) and err.limit == "max_blocks"
    assert err.count == leaves and "leaves" in err.reason
    shape = octomap_file("room.ot").shape
    err = refused(data, max_voxels=int(np.prod(shape)) - 1)
    assert isinstance(err, VoxelMapTooLargeError)
    assert (err.limit, err.shape) == ("max_voxels", shape)
    assert read(data, max_blocks=leaves, max_voxels=int(np.prod(shape))).shape == shape
    # Two leaves at opposite corners of the key space: a box of 2**48 voxels.
    err = refused(octree(TWO_LEAVES_OT))
    assert (err.limit, err.count) == ("max_voxels", 2**48)
    for name in ("room.bt", "room_color.ot"):
        leaves = len(OCTOMAP_TRUTH[name]["leaves"])
        assert refused((DATA / name).read_bytes(), max_blocks=leaves - 1).count == leaves


# --------------------------------------------------------------------------- #
# Fuzzing: truncated and bit-flipped files are read or refused as files, nothing else
# --------------------------------------------------------------------------- #

FUZZED = {name: (DATA / name).read_bytes() for name in (*OCTOMAP_FILES, "small.3dmap")}


def read_or_refuse(data: bytes) -> None:
    try:
        m = read_voxel_map(data, max_voxels=2**40, max_blocks=100_000)
    except MapFileError as err:
        assert err.field == "file" and len(err.reason) < 320
    else:
        assert m.count_voxels().total <= 2**40


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(FUZZED)), st.data())
def test_truncated_files_are_refused_or_read(name, data):
    original = FUZZED[name]
    cut = data.draw(st.integers(0, len(original)))
    read_or_refuse(original[:cut])


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(FUZZED)), st.data())
def test_bit_flipped_files_are_refused_or_read(name, data):
    flipped = bytearray(FUZZED[name])
    for _ in range(data.draw(st.integers(1, 8))):
        position = data.draw(st.integers(0, len(flipped) - 1))
        flipped[position] ^= 1 << data.draw(st.integers(0, 7))
    read_or_refuse(bytes(flipped))


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([OT_MAGIC, BT_MAGIC, b"voxel 3 3 3"]), st.binary(max_size=300))
def test_random_bytes_after_a_header_are_refused_or_read(start, tail):
    read_or_refuse(start + b"\n" + tail)


# --------------------------------------------------------------------------- #
# The entry point: detection, routing, arguments
# --------------------------------------------------------------------------- #


def test_is_voxel_map_routes_uploads():
    for name in FUZZED:
        assert is_voxel_map(FUZZED[name])
    assert is_voxel_map(b"\xef\xbb\xbf\n voxel 1 1 1\n")
    for two_d in [
        (DATA / "random-32-32-10.map").read_bytes(),
        (DATA / "lse_arena.pgm").read_bytes(),
        b'{"info": {}}',
        b"",
        b"voxels 1 1 1\n",
        b"# Octomap OcTre",
    ]:
        assert not is_voxel_map(two_d)
    # The 2-D reader says what the file is, not that it is unknown.
    for voxels in [SMALL_3DMAP, (DATA / "room.ot").read_bytes(), (DATA / "room.bt").read_bytes()]:
        with pytest.raises(MapFileError, match="the file is a 3-D voxel map") as refused_3d:
            read_map(voxels)
        assert refused_3d.value.field == "file"
    err = refused((DATA / "random-32-32-10.map").read_bytes())
    assert err.reason.startswith("unrecognised voxel map format: the file starts with b'type")
    assert refused(b"").reason.startswith("unrecognised voxel map format: the file is empty")


def test_read_voxel_map_checks_its_arguments():
    with pytest.raises(InvalidValueError) as exc_info:
        read(SMALL_3DMAP, unknown=1.5)
    assert exc_info.value.field == "unknown"
    for bad in (0, -1, True, 2.5):
        with pytest.raises(ValueError, match="max_blocks must be a positive integer or None"):
            read(SMALL_3DMAP, max_blocks=bad)
        with pytest.raises(ValueError, match="max_voxels must be a positive integer or None"):
            read(SMALL_3DMAP, max_voxels=bad)
    with pytest.raises(TypeError):
        read("voxel 1 1 1")
    assert read(bytearray(SMALL_3DMAP)).shape == (6, 5, 4)
    assert read(SMALL_3DMAP, unknown=0.9).default == 0.0  # unlisted .3dmap voxels are free
    assert octomap_file("room.ot").default == 0.5
    assert read((DATA / "room.ot").read_bytes(), unknown=0.8).default == 0.8
