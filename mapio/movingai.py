"""Moving AI ``.map`` benchmark grids (N. Sturtevant, IEEE TCIAIG 4(2), 2012)."""

from __future__ import annotations

import numpy as np

from mapio.errors import MapFileError
from mapio.images import check_cells
from mapio.parsers import parse_int

__all__ = ["read_movingai"]

_CLASSES = np.full(256, 255, dtype=np.uint8)
for _ch in b".GS":
    _CLASSES[_ch] = 0
for _ch in b"@OTW":
    _CLASSES[_ch] = 1
del _ch


def read_movingai(data: bytes, max_cells: int | None) -> np.ndarray:
    """The occupancy of a Moving AI grid: ``.``, ``G``, ``S`` free (0); ``@ O T W`` blocked (1).

    Rows and columns in messages count from 0, as in ``.scen`` files; lines from 1.
    CRLF line ends, trailing whitespace and trailing blank lines are tolerated, and
    so is any text after a blank line that follows the ``height`` grid rows.
    """
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    lines = [line.rstrip() for line in data.split(b"\n")]
    while lines and not lines[-1]:
        lines.pop()
    first = 0
    while first < len(lines) and not lines[first]:
        first += 1

    def header(i: int) -> list[str]:
        if i >= len(lines):
            raise MapFileError(
                f"Moving AI header: the file ends at line {i}, before the 'map' line"
            )
        return lines[i].decode("latin-1").split()

    def show(i: int) -> str:
        return lines[i].decode("latin-1")[:40]

    i = first
    words = header(i)
    if words != ["type", "octile"]:
        raise MapFileError(f"line {i + 1}: expected 'type octile', found {show(i)!r}")
    sizes: dict[str, int] = {}
    while True:
        i += 1
        words = header(i)
        if words == ["map"]:
            break
        if len(words) == 2 and words[0] in ("height", "width") and words[0] not in sizes:
            sizes[words[0]] = parse_int(
                words[1], "file", what=f"line {i + 1}: {words[0]}", minimum=1
            )
            continue
        missing = [k for k in ("height", "width") if k not in sizes]
        expected = f"'{missing[0]} N'" if missing else "'map'"
        raise MapFileError(f"line {i + 1}: expected {expected}, found {show(i)!r}")
    for key in ("height", "width"):
        if key not in sizes:
            raise MapFileError(f"line {i + 1}: the header has no '{key}' line before 'map'")
    height, width = sizes["height"], sizes["width"]
    check_cells(height, width, max_cells)

    map_line = i
    rows = lines[map_line + 1 :]
    if len(rows) > height and not rows[height]:
        # A blank line right after the full grid ends it: some published copies
        # append notes (e.g. a citation block) after it.
        del rows[height:]
    while rows and not rows[-1]:
        rows.pop()
    if len(rows) < height:
        raise MapFileError(
            f"line {map_line + 1 + len(rows) + 1}: the header says height {height} but only "
            f"{len(rows)} rows follow the 'map' line (line {map_line + 1})"
        )
    if len(rows) > height:
        raise MapFileError(
            f"line {map_line + 1 + height + 1}: the header says height {height} but "
            f"{len(rows)} rows follow the 'map' line (line {map_line + 1})"
        )
    for r, row in enumerate(rows):  # one check per row, not per cell
        if len(row) != width:
            raise MapFileError(
                f"line {map_line + 2 + r}: expected {width} columns, found {len(row)}"
            )
    chars = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(height, width)
    classes = _CLASSES[chars]
    invalid = classes == 255
    if invalid.any():
        r, c = (int(v) for v in np.unravel_index(int(np.argmax(invalid)), invalid.shape))
        ch = chr(chars[r, c])
        raise MapFileError(
            f"line {map_line + 2 + r} (row {r}, col {c}): unknown character {ch!r}; "
            "expected one of . G S (free) or @ O T W (blocked)"
        )
    return classes.astype(np.float64)
