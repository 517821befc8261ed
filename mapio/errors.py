"""The errors mapio raises: every one names the input at fault (``field``) and says why.

Callers read ``field`` and ``reason`` as data; nothing is parsed out of a
message. Values from the input are echoed only as short excerpts
(:func:`excerpt`), so an error about a huge or hostile value stays small.
"""

from __future__ import annotations

__all__ = [
    "EXCERPT_CHARS",
    "InvalidValueError",
    "MapFileError",
    "MapTooLargeError",
    "VoxelMapTooLargeError",
    "excerpt",
]

EXCERPT_CHARS = 40
"""The most characters of an input value an error message repeats."""


def excerpt(value: object, limit: int = EXCERPT_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters, saying how long it was when cut.

    Containers are described by their type and length instead of being
    printed, so nothing large is ever formatted.
    """
    if isinstance(value, list | tuple | dict | set):
        return f"a {type(value).__name__} of {len(value)} items"
    if isinstance(value, str | bytes) and len(value) > 4 * limit:
        value = value[: 4 * limit]  # repr of the head only: never format a huge value
        cut = True
    else:
        cut = False
    text = repr(value.item() if hasattr(value, "item") else value)
    if len(text) > limit or cut:
        return f"{text[: limit - 3]}... (cut)"
    return text


class InvalidValueError(ValueError):
    """A value that fails a check: a number in a file's header, a request parameter.

    Parameters
    ----------
    field : str
        The input at fault: an upload part (``file``, ``yaml``) or a request
        field (``start``, ``deadline``, ...).
    reason : str
        What is wrong and where, for people.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(reason)
        self.field = field
        self.reason = reason


class MapFileError(InvalidValueError):
    """A map upload that cannot be read; ``field`` is ``"file"`` or ``"yaml"``."""

    def __init__(self, reason: str, field: str = "file") -> None:
        super().__init__(field, reason)


class MapTooLargeError(MapFileError):
    """A map whose header announces more cells than the caller allows.

    Raised from the header, before any pixel is decoded.

    Attributes
    ----------
    height, width : int
        The sizes the file announces.
    max_cells : int
        The limit that was exceeded.
    """

    def __init__(self, height: int, width: int, max_cells: int) -> None:
        super().__init__(
            f"map is {width}x{height} = {width * height} cells, over the limit of {max_cells} cells"
        )
        self.height = height
        self.width = width
        self.max_cells = max_cells


class VoxelMapTooLargeError(MapFileError):
    """A voxel map over one of the caller's two limits, refused before anything that big is built.

    Not a :class:`MapTooLargeError`: a voxel map has no height and width. ``limit``
    says which limit: ``"max_voxels"`` bounds the box (``X * Y * Z``, checked from
    the header of a ``.3dmap``, from the leaves' bounding box of an OctoMap file);
    ``"max_blocks"`` bounds the content (the lines of a ``.3dmap``, the leaves of an
    OctoMap tree), which is what the map's memory grows with.

    Attributes
    ----------
    limit : str
        ``"max_voxels"`` or ``"max_blocks"``.
    count : int
        What the file announces or holds, in the limit's unit.
    maximum : int
        The limit that was exceeded.
    shape : tuple of int or None
        The box ``(X, Y, Z)``, when known.
    """

    def __init__(
        self,
        limit: str,
        count: int,
        maximum: int,
        shape: tuple[int, int, int] | None = None,
        counted: str = "blocks",
    ) -> None:
        if limit == "max_voxels":
            box = "x".join(str(size) for size in shape) + " = " if shape is not None else ""
            reason = f"voxel map is {box}{count} voxels, over the limit of {maximum} voxels"
        else:
            reason = f"voxel map holds {count} {counted}, over the limit of {maximum} blocks"
        super().__init__(f"{reason} ({limit})")
        self.limit = limit
        self.count = count
        self.maximum = maximum
        self.shape = shape
