"""Moving AI ``.3dmap`` voxel maps (Brewer and Sturtevant, "Benchmarks for Pathfinding in 3D
Voxel Space", SoCS 2018).

The first line is ``voxel X Y Z``, the size of the stored volume; every further line
is one blocked voxel ``x y z``, cell ``(x, y, z)`` of that volume. Voxels no line
names are free.
"""

from __future__ import annotations

import re

import numpy as np

from mapio.errors import MapFileError, VoxelMapTooLargeError, excerpt
from mapio.parsers import MAX_INT_DIGITS, parse_int
from mapio.voxels import MAX_AXIS_VOXELS, VoxelMap, disjoint_blocks

__all__ = ["read_movingai3d"]

_OTHER, _DIGIT, _SPACE, _NEWLINE = 0, 1, 2, 3
_CHAR_CLASS = np.full(256, _OTHER, dtype=np.uint8)
_CHAR_CLASS[ord("0") : ord("9") + 1] = _DIGIT
_CHAR_CLASS[list(b" \t\r\v\f")] = _SPACE
_CHAR_CLASS[ord("\n")] = _NEWLINE
_LEADING_BLANKS = re.compile(rb"[ \t\r\n\v\f]*")


def read_movingai3d(data: bytes, max_voxels: int | None, max_blocks: int | None) -> VoxelMap:
    """The blocked voxels of a ``.3dmap``: one block of side 1 (``log2_side`` 0, p = 1) each.

    Parameters
    ----------
    data : bytes
        The file.
    max_voxels : int or None
        The most voxels the box ``X * Y * Z`` may have; checked from the header,
        before anything else is read. The box is never allocated, so this limit is
        about what a caller will do with the box, and can be generous.
    max_blocks : int or None
        The most lines after the header (each names at most one voxel; blank lines
        count too); checked by counting line ends, before anything is parsed. The
        map's memory grows with these lines, so this is the limit that guards it.

    Returns
    -------
    VoxelMap
        ``default`` 0.0 (unlisted voxels are free), no frame, blocks in Morton order.

    Raises
    ------
    MapFileError, InvalidValueError
        For a file that is not such a map; the reason names the line (lines count
        from 1). A voxel listed more than once is one block, not an error; blank
        lines, CRLF line ends and a UTF-8 byte-order mark are accepted. Coordinates
        are unsigned decimal integers of at most 18 digits, inside the volume.
    VoxelMapTooLargeError
        Over ``max_voxels`` or ``max_blocks``.

    Notes
    -----
    The lines are parsed in vectorised passes over the bytes (character classes,
    token edges, one pass per digit position); memory is a few bytes per byte of the
    file and under 200 bytes per line, never anything per voxel of the box. Only
    the first bad line is looked at word by word, with :func:`mapio.parsers.parse_int`,
    to say what is wrong with it.
    """
    start = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    blanks = _LEADING_BLANKS.match(data, start)
    blank_end = blanks.end() if blanks else start
    header_start = max(start, data.rfind(b"\n", start, blank_end) + 1)
    header_line = 1 + data.count(b"\n", start, header_start)
    header_end = data.find(b"\n", header_start)
    body_start = len(data) if header_end < 0 else header_end + 1
    words = data[header_start:body_start].split()
    if len(words) != 4 or words[0] != b"voxel":
        shown = excerpt(data[header_start:body_start].decode("latin-1").strip())
        raise MapFileError(f"line {header_line}: expected 'voxel X Y Z', found {shown}")
    X, Y, Z = (
        parse_int(
            word, "file", what=f"line {header_line}: {axis}", minimum=1, maximum=MAX_AXIS_VOXELS
        )
        for axis, word in zip("XYZ", words[1:], strict=True)
    )
    shape = (X, Y, Z)
    box_voxels = X * Y * Z
    if max_voxels is not None and box_voxels > max_voxels:
        raise VoxelMapTooLargeError("max_voxels", box_voxels, max_voxels, shape=shape)
    lines = data.count(b"\n", body_start) + (
        0 if data.endswith(b"\n") or body_start == len(data) else 1
    )
    if max_blocks is not None and lines > max_blocks:
        raise VoxelMapTooLargeError(
            "max_blocks", lines, max_blocks, shape=shape, counted="lines after its header"
        )

    voxels = _voxel_lines(data, body_start, header_line + 1, shape)
    blocks = np.column_stack((voxels, np.zeros(len(voxels), dtype=np.int64)))
    blocks, probabilities = disjoint_blocks(blocks, np.ones(len(blocks)), shape)
    return VoxelMap(
        shape=shape,
        blocks=blocks,
        probabilities=probabilities,
        default=0.0,
        frame=None,
        source_format="movingai3d",
    )


def _voxel_lines(
    data: bytes, body_start: int, first_line: int, shape: tuple[int, int, int]
) -> np.ndarray:
    """The ``(x, y, z)`` of every non-blank line from ``body_start`` on, as an (n, 3) int64 array.

    ``first_line`` is the number of the body's first line, for messages.
    """
    body = np.frombuffer(data, dtype=np.uint8, offset=body_start)
    index = np.int32 if len(body) < 2**31 else np.int64  # positions: half the bytes if we can
    classes = _CHAR_CLASS[body]
    newlines = np.flatnonzero(classes == _NEWLINE).astype(index)
    bad_chars = np.flatnonzero(classes == _OTHER)[:1]
    digit = (classes == _DIGIT).view(np.int8)
    del classes
    edges = np.diff(digit, prepend=np.int8(0), append=np.int8(0))
    del digit
    token_starts = np.flatnonzero(edges == 1).astype(index)
    token_lengths = np.flatnonzero(edges == -1).astype(index)
    token_lengths -= token_starts
    del edges
    token_line = np.searchsorted(newlines, token_starts).astype(index)  # each token's body line
    tokens_per_line = np.bincount(token_line, minlength=len(newlines) + 1)

    bad_lines = [int(np.searchsorted(newlines, pos)) for pos in bad_chars]
    miscounted = np.flatnonzero((tokens_per_line != 0) & (tokens_per_line != 3))
    bad_lines += miscounted[:1].tolist()
    bad_lines += token_line[np.flatnonzero(token_lengths > MAX_INT_DIGITS)[:1]].tolist()

    # Digits left to right, one pass per digit position; a longer token is a bad line
    # already, its value cut short is never used.
    values = body[token_starts].astype(np.int64)
    values -= ord("0")
    for position in range(1, min(int(token_lengths.max(initial=0)), MAX_INT_DIGITS)):
        has = np.flatnonzero(token_lengths > position)
        values[has] = values[has] * 10 + (body[token_starts[has] + position] - ord("0"))
    del token_starts, token_lengths
    if len(miscounted):  # an error anyway; an earlier line may be outside the volume
        whole = np.flatnonzero(tokens_per_line[token_line] == 3)
        values, token_line = values[whole], token_line[whole]
    voxels = values.reshape(-1, 3)
    outside = np.flatnonzero((voxels >= np.asarray(shape, dtype=np.int64)).any(axis=1))[:1]
    bad_lines += token_line[3 * outside].tolist()
    if bad_lines:
        _refuse_line(data, body_start, newlines, min(bad_lines), first_line, shape)
    return voxels


def _refuse_line(
    data: bytes,
    body_start: int,
    newlines: np.ndarray,
    line: int,
    first_line: int,
    shape: tuple[int, int, int],
) -> None:
    """Raise the error for body line ``line``, found bad by the vectorised checks."""
    begin = body_start + (int(newlines[line - 1]) + 1 if line > 0 else 0)
    end = body_start + int(newlines[line]) if line < len(newlines) else len(data)
    text = data[begin:end]
    number = first_line + line
    words = text.split()
    if len(words) != 3:
        raise MapFileError(
            f"line {number}: expected a voxel 'x y z' (3 numbers), found {len(words)} words: "
            f"{excerpt(text.decode('latin-1').strip())}"
        )
    for axis, word, size in zip("xyz", words, shape, strict=True):
        parse_int(word, "file", what=f"line {number}: {axis}", minimum=0, maximum=size - 1)
    raise MapFileError(
        f"line {number}: coordinates are unsigned decimal integers separated by spaces, found "
        f"{excerpt(text.decode('latin-1').strip())}"
    )
