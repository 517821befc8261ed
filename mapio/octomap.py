"""OctoMap octree files (K. M. Wurm, A. Hornung et al.): the full ``.ot`` and the binary ``.bt``.

Both start with a text header, as OctoMap's ``AbstractOcTree::readHeader`` reads it:
the magic first line, then ``id <tree type>``, ``size <nodes>``, ``res <metres>``
(any order; ``#`` comment lines and lines of other keywords are skipped), then a
line ``data``, after which the nodes follow in depth-first order, children in
order 0..7 (OctoMap's ``readNodesRecurs`` / ``readBinaryNode``):

``.ot`` (``# Octomap OcTree file``; ``OcTree`` or ``ColorOcTree``)
    Every node is a little-endian float32 log-odds (a ``ColorOcTree`` node then
    has 3 colour bytes, skipped here) and one byte whose bit ``i`` says child ``i``
    exists; existing children follow, each in full. Leaves are the nodes with no
    child; p = 1 - 1 / (1 + exp(log-odds)).
``.bt`` (``# Octomap OcTree binary file``)
    Every inner node is 2 bytes, 2 bits per child (child ``i`` is bits ``2i, 2i+1``
    of the little-endian 16-bit word): ``00`` unknown (absent), ``10`` (bit ``2i``
    set) a free leaf, ``01`` an occupied leaf, ``11`` an inner node, whose 2 bytes
    follow. The root is always inner. The file keeps only the max-likelihood class
    of a leaf; this reader gives it the probability OctoMap's own ``readBinary``
    gives, from OctoMap's default clamping thresholds: occupied
    :data:`BT_OCCUPIED_PROBABILITY` (0.971), free :data:`BT_FREE_PROBABILITY`
    (0.1192), which are also the values a well observed voxel of an ``.ot`` file
    is clamped to.

Keys and voxels
    OctoMap addresses voxels by 16-bit keys per axis (tree depth 16): key ``k``
    is the voxel ``[(k - 32768) res, (k - 32767) res)`` in metres, so key 32768
    starts at the origin. A node at depth ``d`` (the root is depth 0) is the
    aligned cube of ``2**(16 - d)`` keys per axis; child ``i`` of a node takes the
    upper half of x if bit 0 of ``i`` is set, of y for bit 1, of z for bit 2.
    The map's voxel ``(x, y, z)`` is the key ``(x, y, z) + offset``: the box is
    the bounding box of the tree's leaves, its low corner moved down to a multiple
    of the largest leaf's side (so every leaf stays aligned, at the cost of less
    than one such side of unknown voxels below the leaves) and its far faces where
    the last leaves end, so no block reaches past them. The frame's origin is
    ``(offset - 32768) * res``.

Limits
    Memory grows with the nodes (bounded by the file's bytes: a ``.ot`` node is 5
    or 8 bytes, a ``.bt`` inner node 2 bytes for up to 8 nodes) and the leaves,
    which ``max_blocks`` bounds before the tree is decoded; ``max_voxels`` bounds
    the box, known once the leaves are. Measured (``bench/voxel_read.py``): a
    1.3 M-node ``.ot`` peaks at about 85 bytes a node while read, and the map
    keeps 40 bytes a leaf.

The node stream is decoded without a loop over nodes (see :func:`_lay_out`): the
running count of nodes announced but not yet read validates the stream's end
(truncation, trailing bytes) in one cumulative sum, and gives every node's subtree;
depths and keys are prefix sums over those.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mapio.errors import InvalidValueError, MapFileError, VoxelMapTooLargeError, excerpt
from mapio.frame import RESOLUTION_RANGE_M
from mapio.parsers import parse_float, parse_int
from mapio.voxels import OCTANT_OFFSETS, VoxelFrame, VoxelMap, morton_codes

__all__ = [
    "BT_FREE_PROBABILITY",
    "BT_MAGIC",
    "BT_OCCUPIED_PROBABILITY",
    "HEADER_MAX_BYTES",
    "KEY_ORIGIN",
    "MAX_SIZE",
    "OT_MAGIC",
    "TREE_DEPTH",
    "probability_from_log_odds",
    "read_octomap",
]

OT_MAGIC = b"# Octomap OcTree file"
BT_MAGIC = b"# Octomap OcTree binary file"
TREE_DEPTH = 16
"""Levels below the root of every OctoMap tree (``OcTreeBaseImpl``'s ``tree_depth``)."""
KEY_ORIGIN = 2 ** (TREE_DEPTH - 1)
"""The key of the voxel whose lowest corner is the origin (``tree_max_val``, 32768)."""
HEADER_MAX_BYTES = 65536
"""Where the ``data`` line must have been found (OctoMap writes about 130 bytes)."""
MAX_SIZE = 2**32 - 1
"""The largest ``size``: OctoMap reads it as a 32-bit unsigned."""
BT_OCCUPIED_PROBABILITY = 0.971
"""p of an occupied ``.bt`` leaf: OctoMap's default ``clamping_thres_max``."""
BT_FREE_PROBABILITY = 0.1192
"""p of a free ``.bt`` leaf: OctoMap's default ``clamping_thres_min``."""

_OT_NODES = {
    "OcTree": np.dtype([("log_odds", "<f4"), ("children", "u1")]),
    "ColorOcTree": np.dtype([("log_odds", "<f4"), ("colour", "V3"), ("children", "u1")]),
}
_BT_TREE_TYPES = ("OcTree", "ColorOcTree", "OcTreeStamped")  # one binary encoding for all
_LEGACY_OCTREE_ID = "1"  # a deprecated id, which OctoMap's reader takes for OcTree

_POPCOUNT = np.array([bin(mask).count("1") for mask in range(256)], dtype=np.uint8)
_NTH_CHILD = np.zeros((256, 8), dtype=np.uint8)
"""``[mask, k]``: the octant of a node's ``k``-th child; bit ``i`` of ``mask`` is child ``i``."""
for _mask in range(256):
    _present = [octant for octant in range(8) if _mask >> octant & 1]
    _NTH_CHILD[_mask, : len(_present)] = _present
del _mask, _present


def probability_from_log_odds(log_odds: np.ndarray) -> np.ndarray:
    """``p = 1 - 1 / (1 + exp(L))``, OctoMap's ``probability()``, without overflow.

    Computed as ``(1 + tanh(L / 2)) / 2``, the same function, finite for every
    finite ``L``.
    """
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(log_odds, dtype=np.float64)))


@dataclass(frozen=True)
class _Header:
    tree_type: str
    size: int
    resolution: float
    data_offset: int  # the byte where the nodes start


def read_octomap(
    data: bytes, max_voxels: int | None, max_blocks: int | None, unknown: float
) -> VoxelMap:
    """The leaves of an OctoMap ``.ot`` or ``.bt`` file as blocks (see the module's notes).

    Parameters
    ----------
    data : bytes
        The file; it starts with :data:`OT_MAGIC` or :data:`BT_MAGIC`.
    max_voxels : int or None
        The most voxels the box (the leaves' bounding box) may have.
    max_blocks : int or None
        The most leaves; counted before the tree is decoded.
    unknown : float
        The map's ``default``: p of the voxels the tree never observed.

    Raises
    ------
    MapFileError, InvalidValueError
        For a file that is not such a tree; the reason names the header line or
        the byte offset of the node at fault. A tree with no leaf (``size 0``)
        is refused: it knows no voxel, so it has no box.
    VoxelMapTooLargeError
        Over ``max_voxels`` or ``max_blocks``.
    """
    binary = data.startswith(BT_MAGIC)
    kind = ".bt" if binary else ".ot"
    header = _read_header(data, kind)
    supported = _BT_TREE_TYPES if binary else tuple(_OT_NODES)
    if header.tree_type not in supported:
        raise MapFileError(
            f"OctoMap {kind}: tree type {excerpt(header.tree_type)} is not supported; "
            f"expected one of {', '.join(supported)}"
        )
    available = len(data) - header.data_offset
    if header.size == 0:
        if available:
            raise MapFileError(
                f"OctoMap {kind}: the header's size is 0 but {available} bytes follow 'data'"
            )
        raise MapFileError(f"OctoMap {kind}: the tree is empty (size 0), so it knows no voxel")
    if binary:
        corners, log2_side, probabilities = _bt_leaves(data, header, max_blocks)
    else:
        node = _OT_NODES[header.tree_type]
        corners, log2_side, probabilities = _ot_leaves(data, header, node, max_blocks)
    return _voxel_map(
        kind, corners, log2_side, probabilities, header.resolution, max_voxels, unknown
    )


def _read_header(data: bytes, kind: str) -> _Header:
    """The header's fields, and where the nodes start: right after the ``data`` line."""
    limit = min(len(data), HEADER_MAX_BYTES)
    fields: dict[bytes, tuple[bytes, int]] = {}  # keyword: (value, line)
    pos = data.find(b"\n", 0, limit) + 1  # the magic line's own rest is ignored, as by OctoMap
    line = 1
    while 0 < pos <= len(data):
        line += 1
        end = data.find(b"\n", pos, limit)
        if end < 0 and limit < len(data):
            break
        end = len(data) if end < 0 else end
        text = data[pos:end]
        words = text.split()
        where = f"OctoMap {kind} header, line {line}"
        if words and words[0] == b"data":
            return _header_from(fields, kind, where, data_offset=min(end + 1, len(data)))
        if words and words[0] in (b"id", b"size", b"res"):
            if len(words) != 2:
                shown = excerpt(text.decode("latin-1").strip())
                raise MapFileError(f"{where}: expected '{words[0].decode()} VALUE', found {shown}")
            if words[0] in fields:
                raise MapFileError(f"{where}: a second '{words[0].decode()}' line")
            fields[words[0]] = (words[1], line)
        # Blank lines, '#' comments and other keywords are skipped, as OctoMap does.
        pos = end + 1
    if limit < len(data):
        raise MapFileError(f"OctoMap {kind} header: no 'data' line in its first {limit} bytes")
    raise MapFileError(f"OctoMap {kind} header: the file ends (line {line}) before a 'data' line")


def _header_from(
    fields: dict[bytes, tuple[bytes, int]], kind: str, where: str, data_offset: int
) -> _Header:
    for name in (b"id", b"size", b"res"):
        if name not in fields:
            raise MapFileError(f"{where}: 'data' comes before any '{name.decode()}' line")
    (tree_id, _), (size, size_line), (res, res_line) = (
        fields[b"id"],
        fields[b"size"],
        fields[b"res"],
    )
    tree_type = tree_id.decode("latin-1")
    low, high = RESOLUTION_RANGE_M
    return _Header(
        tree_type="OcTree" if tree_type == _LEGACY_OCTREE_ID else tree_type,
        size=parse_int(
            size,
            "file",
            what=f"OctoMap {kind} header, line {size_line}: size",
            minimum=0,
            maximum=MAX_SIZE,
        ),
        resolution=parse_float(
            res,
            "file",
            what=f"OctoMap {kind} header, line {res_line}: res (metres per voxel)",
            minimum=low,
            maximum=high,
        ),
        data_offset=data_offset,
    )


def _check_blocks_limit(leaves: int, max_blocks: int | None) -> None:
    if max_blocks is not None and leaves > max_blocks:
        raise VoxelMapTooLargeError("max_blocks", leaves, max_blocks, counted="leaves")


def _ot_leaves(
    data: bytes, header: _Header, node: np.dtype, max_blocks: int | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Key corners, log2 sides and probabilities of a ``.ot`` tree's leaves."""
    start, size = header.data_offset, header.size
    available = len(data) - start

    def offset(index: int) -> int:
        return start + index * node.itemsize

    if size * node.itemsize > available:
        raise MapFileError(
            f"OctoMap .ot: size {size} needs {size * node.itemsize} bytes of nodes from byte "
            f"offset {start}, but the file has {available} there: more nodes than its bytes "
            "can hold (truncated?)"
        )
    nodes = np.frombuffer(data, dtype=node, count=available // node.itemsize, offset=start)
    masks = nodes["children"]
    leaves = np.flatnonzero(masks[:size] == 0)
    _check_blocks_limit(len(leaves), max_blocks)
    used, owed = _walk(masks, TREE_DEPTH, offset, ".ot")
    if used != size:
        raise MapFileError(
            f"OctoMap .ot: the tree ends after {used} nodes, at byte offset {offset(used)}, "
            f"but the header's size is {size}"
        )
    if available > size * node.itemsize:
        raise MapFileError(
            f"OctoMap .ot: {available - size * node.itemsize} bytes follow the tree's last node "
            f"(from byte offset {offset(size)})"
        )
    nodes, masks = nodes[:size], masks[:size]
    log_odds = nodes["log_odds"]
    not_finite = np.flatnonzero(~np.isfinite(log_odds))[:1]
    if len(not_finite):
        index = int(not_finite[0])
        raise MapFileError(
            f"OctoMap .ot: the node at byte offset {offset(index)} has log-odds "
            f"{float(log_odds[index])}, not a finite number"
        )
    depth, keys = _lay_out(masks, owed, TREE_DEPTH, offset, ".ot")
    return (
        np.take(keys, leaves, axis=0),
        TREE_DEPTH - depth[leaves],
        probability_from_log_odds(log_odds[leaves]),
    )


def _bt_leaves(
    data: bytes, header: _Header, max_blocks: int | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Key corners, log2 sides and probabilities of a ``.bt`` tree's leaves."""
    start, size = header.data_offset, header.size
    available = len(data) - start

    def offset(index: int) -> int:
        return start + 2 * index

    if size > 1 + 4 * available:
        raise MapFileError(
            f"OctoMap .bt: size {size} is more nodes than the {available} bytes from byte "
            f"offset {start} can hold (2 bytes describe at most 8 nodes)"
        )
    words = np.frombuffer(data, dtype="<u2", count=available // 2, offset=start)
    codes = [((words >> (2 * octant)) & 3).astype(np.uint8) for octant in range(8)]
    del words
    leaf_count = sum(int(np.count_nonzero((code == 1) | (code == 2))) for code in codes)
    _check_blocks_limit(leaf_count, max_blocks)  # of every record: the tree's or more
    inner_masks = np.zeros(len(codes[0]), dtype=np.uint8)
    for octant, code in enumerate(codes):
        inner_masks |= (code == 3).astype(np.uint8) << octant
    used, owed = _walk(inner_masks, TREE_DEPTH - 1, offset, ".bt")
    codes = [code[:used] for code in codes]
    nodes = 1 + sum(int(np.count_nonzero(code)) for code in codes)
    if nodes != size:
        raise MapFileError(
            f"OctoMap .bt: the tree holds {nodes} nodes (ending at byte offset {offset(used)}) "
            f"but the header's size is {size}"
        )
    if available > 2 * used:
        raise MapFileError(
            f"OctoMap .bt: {available - 2 * used} bytes follow the tree's last node (from byte "
            f"offset {offset(used)})"
        )
    depth, keys = _lay_out(inner_masks[:used], owed, TREE_DEPTH - 1, offset, ".bt")
    corners, log2_side, probabilities = [], [], []
    for octant, code in enumerate(codes):
        parents = np.flatnonzero((code == 1) | (code == 2))
        child_log2_side = TREE_DEPTH - 1 - depth[parents].astype(np.int32)
        child_offset = OCTANT_OFFSETS[octant] * np.left_shift(1, child_log2_side)[:, None]
        corners.append(np.take(keys, parents, axis=0) + child_offset)
        log2_side.append(child_log2_side)
        probabilities.append(
            np.where(code[parents] == 2, BT_OCCUPIED_PROBABILITY, BT_FREE_PROBABILITY)
        )
    return np.concatenate(corners), np.concatenate(log2_side), np.concatenate(probabilities)


def _walk(
    masks: np.ndarray, deepest: int, offset: Callable[[int], int], kind: str
) -> tuple[int, np.ndarray]:
    """How many nodes of the stream one tree takes, and what each of them is owed.

    ``owed[i]`` counts the nodes announced and not yet read when node ``i`` is
    reached: 1 at the root; each node read is no longer owed and announces its
    children, so ``owed`` falls by at most 1 a node, and the tree ends where it
    reaches 0 (``owed[used] = 0``). A node at depth ``d`` is reached with at most
    ``1 + 7 d`` owed (7 later siblings a level), so past ``1 + 7 (deepest + 1)`` the
    stream is too deep; within that, ``owed`` fits int16.

    Returns
    -------
    used : int
    owed : ndarray of int16, shape (used + 1,)
    """
    owed_after = np.cumsum(_POPCOUNT[masks].astype(np.int64) - 1)
    owed_after += 1
    ends = np.flatnonzero(owed_after == 0)[:1]
    if not len(ends):
        pending = int(owed_after[-1]) if len(owed_after) else 1
        raise MapFileError(
            f"OctoMap {kind}: the nodes end at byte offset {offset(len(masks))} inside the "
            f"tree, {pending} more announced (truncated)"
        )
    used = int(ends[0]) + 1
    too_deep = np.flatnonzero(owed_after[: used - 1] > 1 + 7 * (deepest + 1))[:1]
    if len(too_deep):
        _refuse_depth(int(too_deep[0]) + 1, offset, kind)
    owed = np.empty(used + 1, dtype=np.int16)
    owed[0] = 1
    owed[1:] = owed_after[:used]
    return used, owed


def _lay_out(
    masks: np.ndarray, owed: np.ndarray, deepest: int, offset: Callable[[int], int], kind: str
) -> tuple[np.ndarray, np.ndarray]:
    """The depth and the lowest key corner of every node of one tree's depth-first stream.

    ``masks[i]`` has bit ``c`` set when node ``i`` has child ``c`` in the stream;
    ``owed`` is from :func:`_walk`. Nodes at depth ``deepest`` may not have children.

    In a depth-first stream a node's subtree is the run from it to its end, the
    first later node reached with one fewer owed. So a node's depth is how many
    earlier nodes' runs it is inside, and its key corner is the sum, over its
    ancestors and itself, of the offset each takes in its parent: both prefix
    sums, of run ends and of offsets added at a run's start and taken off at its
    end. A node's parent is the last node before it one level up; which child it
    is follows from how many of its parent's children are still owed.

    Returns
    -------
    depth : ndarray of int8, shape (n,)
    keys : ndarray of int32, shape (n, 3)
    """
    n = len(masks)
    run_end = _next_with(owed, n, after=True)
    ended = np.cumsum(np.bincount(run_end, minlength=n + 1)[:n])
    ended -= np.arange(n)
    too_deep = np.flatnonzero(ended < -deepest)[:1]  # depth = -ended: the runs a node is in
    if len(too_deep):
        _refuse_depth(int(too_deep[0]), offset, kind)
    depth = (-ended).astype(np.int8)
    del ended

    parent = _next_with(depth, n, after=False)
    parent[0] = 0  # the root has none; its offset below is 0 anyway
    rank = owed[parent + 1] - owed[:n]  # the parent's children read before this one
    octant = _NTH_CHILD[masks[parent], rank]
    del parent, rank
    side = np.left_shift(np.int32(1), TREE_DEPTH - depth.astype(np.int32))
    keys = np.empty((n, 3), dtype=np.int32)
    for axis in range(3):
        step = OCTANT_OFFSETS[:, axis].astype(np.int32)[octant] * side
        step[0] = 0
        step -= np.bincount(run_end, weights=step, minlength=n + 1)[:n].astype(np.int32)
        np.cumsum(step, out=keys[:, axis])
    return depth, keys


def _next_with(values: np.ndarray, count: int, *, after: bool) -> np.ndarray:
    """For each ``i < count``: the first ``j > i`` (``after``) or the last ``j < i`` with
    ``values[j] == values[i] - 1``, where there is one (else any index).

    ``values`` holds small non-negative integers (indices ``count`` and up only 0),
    so a stable sort groups the indices by value in linear time, and each group's
    answers are one pass of binary searches in the group below: a loop over the
    values, not the nodes.
    """
    by_value = np.argsort(values, kind="stable")
    group_start = np.concatenate(([0], np.cumsum(np.bincount(values))))
    result = np.zeros(len(values), dtype=np.int64)
    for value in range(1, len(group_start) - 1):
        lower = by_value[group_start[value - 1] : group_start[value]]
        group = by_value[group_start[value] : group_start[value + 1]]
        if not (len(lower) and len(group)):
            continue
        found = np.searchsorted(lower, group, side="right" if after else "left")
        if not after:
            found -= 1
        result[group] = lower[np.clip(found, 0, len(lower) - 1)]
    return result[:count]


def _refuse_depth(index: int, offset: Callable[[int], int], kind: str) -> None:
    raise MapFileError(
        f"OctoMap {kind}: the node at byte offset {offset(index)} lies deeper than OctoMap's "
        f"{TREE_DEPTH} levels"
    )


def _voxel_map(
    kind: str,
    corners: np.ndarray,
    log2_side: np.ndarray,
    probabilities: np.ndarray,
    resolution: float,
    max_voxels: int | None,
    unknown: float,
) -> VoxelMap:
    """The map of leaves given by their key corners: the box, the frame, Morton order."""
    if not len(corners):
        raise MapFileError(f"OctoMap {kind}: the tree has no leaf, so it knows no voxel")
    log2_side = log2_side.astype(np.int64)
    largest = 1 << int(log2_side.max())
    offset = corners.min(axis=0) // largest * largest
    xyz = corners  # the readers' own array: moved to the box in place
    xyz -= offset
    side = np.left_shift(1, log2_side)
    X, Y, Z = (int((xyz[:, axis] + side).max()) for axis in range(3))
    del side
    box_voxels = X * Y * Z
    if max_voxels is not None and box_voxels > max_voxels:
        raise VoxelMapTooLargeError("max_voxels", box_voxels, max_voxels, shape=(X, Y, Z))
    origin = [float(key - KEY_ORIGIN) * resolution for key in offset]
    try:
        frame = VoxelFrame.checked(resolution, origin, (X, Y, Z), "file")
    except InvalidValueError as exc:
        raise MapFileError(
            f"OctoMap {kind}: at res {resolution:g} the tree's corner is too far out: {exc.reason}"
        ) from None
    order = np.argsort(morton_codes(xyz), kind="stable")
    blocks = np.empty((len(order), 4), dtype=np.int64)
    blocks[:, :3] = np.take(xyz, order, axis=0)
    blocks[:, 3] = log2_side[order]
    return VoxelMap(
        shape=(X, Y, Z),
        blocks=blocks,
        probabilities=probabilities[order],
        default=unknown,
        frame=frame,
        source_format="octomap_bt" if kind == ".bt" else "octomap_ot",
    )
