"""Readers that turn the map files robotics people already have into an occupancy grid.

Every reader takes the file's bytes (never a path or a file name: the format is
detected from the content) and returns a :class:`LoadedMap` whose ``occupancy``
is a float64 array of probabilities of occupancy in ``[0, 1]``, row 0 being the
top row of the picture.

Supported inputs
----------------
* ROS ``map_server`` maps: a PGM (P2/P5) or PNG image plus its YAML. The YAML
  keys and the pixel rules follow nav2's ``nav2_map_server/src/map_io.cpp``
  (``loadMapYaml`` / ``loadMapFromFile``), see :func:`read_map`.
* A bare PGM or PNG image: ``p = 1 - shade`` (dark is occupied), no world frame.
* A ``nav_msgs/OccupancyGrid`` as JSON (``{"info": {...}, "data": [...]}``).
* Moving AI ``.map`` benchmark grids.
* NumPy ``.npy`` arrays.

Every problem with a file raises :class:`MapFileError` (a ``ValueError``) whose
message says what is wrong and where, and whose ``field`` names the upload part
at fault (``"file"`` or ``"yaml"``).
"""

from __future__ import annotations

import io
import json
import math
import re
import struct
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml
from PIL import Image

__all__ = [
    "DEFAULT_UNKNOWN",
    "LoadedMap",
    "MapFileError",
    "MapTooLargeError",
    "block_centers",
    "cell_center",
    "read_map",
    "world_to_cell",
]

DEFAULT_UNKNOWN = 0.5
"""Occupancy probability given to a cell whose state the map does not know.

0.5 is the maximum-entropy belief about a cell nobody observed: it claims
neither free nor occupied. At the service's default epsilon of 0.5 such a cell
stays traversable but costs more than known free space, which is what nav2's
planners do with ``allow_unknown: true``.
"""

SOURCE_FORMATS = ("ros_map_server", "image", "occupancy_grid_json", "movingai", "npy")

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_NPY_MAGIC = b"\x93NUMPY"
_WHITESPACE = b" \t\n\r\v\f"
_DIGITS = b"0123456789"
_NEWLINE = re.compile(rb"[\r\n]")
_ROS_YAML_IMAGE = re.compile(rb"^[ \t]*image[ \t]*:[ \t]*(\S[^\r\n]*)", re.MULTILINE)
_ROS_YAML_RESOLUTION = re.compile(rb"^[ \t]*resolution[ \t]*:", re.MULTILINE)


class MapFileError(ValueError):
    """A map upload that cannot be read.

    Parameters
    ----------
    message
        What is wrong and where (a line, a row and column, a header field).
    field
        Which upload part is at fault: ``"file"`` (the map itself) or ``"yaml"``
        (the ROS map_server metadata).
    """

    def __init__(self, message: str, field: str = "file") -> None:
        super().__init__(message)
        self.field = field


class MapTooLargeError(MapFileError):
    """A map whose header announces more cells than the caller allows.

    Raised from the header, before any pixel is decoded.

    Attributes
    ----------
    height, width
        The sizes the file announces.
    max_cells
        The limit that was exceeded.
    """

    def __init__(self, height: int, width: int, max_cells: int) -> None:
        super().__init__(
            f"map is {width}x{height} = {width * height} cells, "
            f"over the limit of {max_cells} cells",
            field="file",
        )
        self.height = height
        self.width = width
        self.max_cells = max_cells


@dataclass(frozen=True)
class LoadedMap:
    """A map read from a file.

    Attributes
    ----------
    occupancy
        float64 array of shape ``(H, W)``, probabilities of occupancy in
        ``[0, 1]``; row 0 is the TOP row of the picture (the map's highest y).
    resolution
        Metres per cell, or ``None`` when the file has no world frame.
    origin
        ``(x, y, yaw)`` of the lower-left corner of the bottom-left cell, as in
        ROS, or ``None`` when the file has no world frame.
    source_format
        One of ``"ros_map_server"``, ``"image"``, ``"occupancy_grid_json"``,
        ``"movingai"``, ``"npy"``.
    """

    occupancy: np.ndarray
    resolution: float | None
    origin: tuple[float, float, float] | None
    source_format: str


# --------------------------------------------------------------------------- #
# Entry point
# --------------------------------------------------------------------------- #


def read_map(
    data: bytes,
    yaml_text: bytes | None = None,
    unknown: float = DEFAULT_UNKNOWN,
    max_cells: int | None = None,
) -> LoadedMap:
    """Read a map file's bytes into a probabilistic occupancy grid.

    The format is detected from the content (magic bytes and headers), never
    from a file name.

    Parameters
    ----------
    data
        The map file. With ``yaml_text`` it must be the PGM or PNG image that
        the YAML describes; without it, any supported format.
    yaml_text
        The ROS map_server YAML, or ``None``.
    unknown
        Occupancy probability stored for cells the file marks unknown
        (ROS value -1, non-opaque pixels where nav2 says so).
    max_cells
        If given, files whose header announces more than this many cells raise
        :class:`MapTooLargeError` before their pixels are decoded.

    Returns
    -------
    LoadedMap

    Raises
    ------
    MapFileError
        For every file that cannot be read; ``field`` says which part.
    MapTooLargeError
        For a file over ``max_cells``.
    ValueError
        If ``unknown`` is not in ``[0, 1]`` or ``max_cells`` is not positive.

    Notes
    -----
    ROS map_server rules, as in nav2's ``loadMapFromFile`` (the per-pixel
    implementation shipped up to Jazzy):

    * ``shade`` in ``[0, 1]`` is the mean of the R, G, B channels divided by the
      maximum sample value (a grey pixel has R = G = B). In trinary mode an
      image with an alpha channel has its alpha averaged in as a fourth
      channel: ``shade = (R + G + B + A) / 4 / max``.
    * ``occ = shade if negate else 1 - shade``.
    * trinary (default): ``occ > occupied_thresh`` -> 100,
      ``occ < free_thresh`` -> 0, otherwise unknown.
    * scale: a pixel that is not fully opaque is unknown; otherwise as trinary
      but the band ``free_thresh <= occ <= occupied_thresh`` becomes
      ``rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100)``
      (round half to even).
    * raw: ``v = round(shade * 255)`` (half away from zero), ``negate`` is
      ignored; ``v`` in 0..100 is kept, anything else is unknown.

    The stored probability is ``value / 100``, unknown -> ``unknown``. The
    picture is not flipped: row 0 stays the image's top row, which nav2 stores
    as the OccupancyGrid's last row.

    The YAML must hold ``image``, ``resolution``, ``origin`` (3 numbers),
    ``occupied_thresh`` and ``free_thresh``; ``mode`` defaults to trinary (any
    case) as in nav2. Two deviations from nav2's ``loadMapYaml``: a missing
    ``negate`` reads as 0 (nav2 refuses the file), and the thresholds must lie
    in ``[0, 1]`` with ``free_thresh < occupied_thresh`` (nav2 checks that only
    when saving).

    nav2's development branch replaced the per-pixel loop in 2025
    (ros-navigation/navigation2 PR #5071) by a vectorised one whose rules
    differ at the edges (luminance grey instead of the channel mean, ``>=`` /
    ``<=`` thresholds, any non-opaque pixel unknown, raw = the grey byte);
    the rules above are those of the released map_server.
    """
    if not (isinstance(unknown, int | float) and 0.0 <= unknown <= 1.0):
        raise ValueError(f"unknown must be a probability in [0, 1], got {unknown!r}")
    if max_cells is not None and (
        isinstance(max_cells, bool) or not isinstance(max_cells, int) or max_cells < 1
    ):
        raise ValueError(f"max_cells must be a positive integer or None, got {max_cells!r}")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"data must be bytes, got {type(data).__name__}")
    data = bytes(data)
    unknown = float(unknown)

    if yaml_text is not None:
        params = _parse_ros_yaml(yaml_text)
        kind = _image_kind(data)
        if kind is None:
            raise MapFileError(
                "a ROS map_server YAML was given, so the map file must be its PGM or PNG "
                f"image, but the file {_describe_start(data)}"
            )
        image = _decode_image(data, kind, max_cells)
        occupancy = _ros_occupancy(image, params, unknown)
        return LoadedMap(occupancy, params.resolution, params.origin, "ros_map_server")

    kind = _image_kind(data)
    if kind is not None:
        image = _decode_image(data, kind, max_cells)
        return LoadedMap(_plain_image_occupancy(image, unknown), None, None, "image")
    if data.startswith(_NPY_MAGIC):
        return _read_npy(data, max_cells)
    head = data[:4096].lstrip(b"\xef\xbb\xbf" + _WHITESPACE)[:16]
    if head.startswith(b"{"):
        return _read_occupancy_grid_json(data, unknown, max_cells)
    if re.match(rb"type[ \t]", head):
        return _read_movingai(data, max_cells)
    if not data:
        raise MapFileError("unrecognised map format: the file is empty")
    if not data.strip():
        raise MapFileError("unrecognised map format: the file holds only whitespace")
    image = _ROS_YAML_IMAGE.search(data[:65536])
    if image is not None and _ROS_YAML_RESOLUTION.search(data[:65536]):
        named = image[1].decode("utf-8", "replace").strip().strip("'\"")[:80]
        raise MapFileError(
            "the file is a ROS map_server YAML (it has 'image:' and 'resolution:' keys), not a "
            f"map: send it as the YAML and the image it names ({named!r}) as the map file"
        )
    raise MapFileError(
        f"unrecognised map format: the file {_describe_start(data)}; expected a PGM or PNG "
        "image (with or without its ROS YAML), OccupancyGrid JSON, a Moving AI .map or a "
        ".npy array"
    )


def _describe_start(data: bytes) -> str:
    if not data:
        return "is empty"
    return f"starts with {data[:16]!r} ({len(data)} bytes)"


def _check_cells(height: int, width: int, max_cells: int | None) -> None:
    if max_cells is not None and height * width > max_cells:
        raise MapTooLargeError(height, width, max_cells)


# --------------------------------------------------------------------------- #
# ROS map_server YAML
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class _RosParams:
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _as_float(value: Any) -> float | None:
    """A YAML scalar as a finite float, or None.

    yaml-cpp's ``as<double>()`` (what nav2 uses) converts any scalar that reads as a
    number, while PyYAML's YAML 1.1 resolver leaves e.g. ``1e-05`` or ``'0.25'`` as
    strings: accept those too.
    """
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            return None
    if not _is_number(value) or not math.isfinite(value):
        return None
    return float(value)


def _yaml_number(doc: dict[str, Any], key: str) -> float:
    if key not in doc or doc[key] is None:
        raise MapFileError(f"map YAML: missing required key '{key}'", field="yaml")
    value = _as_float(doc[key])
    if value is None:
        raise MapFileError(f"map YAML: '{key}' must be a number, got {doc[key]!r}", field="yaml")
    return value


def _parse_ros_yaml(yaml_text: bytes) -> _RosParams:
    """Validate the keys nav2's ``loadMapYaml`` reads."""
    if isinstance(yaml_text, str):
        yaml_text = yaml_text.encode()
    try:
        doc = yaml.safe_load(bytes(yaml_text))
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MapFileError(f"map YAML: cannot parse{where}: {problem}", field="yaml") from None
    if not isinstance(doc, dict):
        raise MapFileError(
            f"map YAML: expected a mapping of keys (image, resolution, ...), "
            f"got {type(doc).__name__}",
            field="yaml",
        )

    image = doc.get("image")
    if image is None:
        raise MapFileError("map YAML: missing required key 'image'", field="yaml")
    if not isinstance(image, str) or not image.strip():
        raise MapFileError(
            f"map YAML: 'image' must name the image file, got {image!r}", field="yaml"
        )

    resolution = _yaml_number(doc, "resolution")
    if resolution <= 0:
        raise MapFileError(
            f"map YAML: 'resolution' must be positive (metres per cell), got {resolution}",
            field="yaml",
        )

    origin = doc.get("origin")
    if origin is None:
        raise MapFileError("map YAML: missing required key 'origin'", field="yaml")
    origin_values = [_as_float(v) for v in origin] if isinstance(origin, list) else []
    if len(origin_values) != 3 or any(v is None for v in origin_values):
        raise MapFileError(
            f"map YAML: 'origin' must be a list of 3 numbers [x, y, yaw], got {origin!r}",
            field="yaml",
        )

    occupied = _yaml_number(doc, "occupied_thresh")
    free = _yaml_number(doc, "free_thresh")
    for key, value in (("occupied_thresh", occupied), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise MapFileError(f"map YAML: '{key}' must be in [0, 1], got {value}", field="yaml")
    if not free < occupied:
        raise MapFileError(
            f"map YAML: thresholds out of order: free_thresh ({free}) must be smaller than "
            f"occupied_thresh ({occupied})",
            field="yaml",
        )

    # nav2 requires 'negate' (an int, or a bool); a missing one is read as 0 here.
    negate = doc.get("negate", 0)
    if negate is None:
        negate = 0
    if isinstance(negate, str) and negate.strip().lstrip("+-").isdigit():
        negate = int(negate)
    if not isinstance(negate, int):
        raise MapFileError(
            f"map YAML: 'negate' must be 0/1 or true/false, got {negate!r}", field="yaml"
        )

    mode = doc.get("mode", "trinary")
    if mode is None:
        mode = "trinary"
    if not isinstance(mode, str) or mode.lower() not in ("trinary", "scale", "raw"):
        raise MapFileError(
            f"map YAML: unsupported mode {mode!r}; expected 'trinary', 'scale' or 'raw'",
            field="yaml",
        )

    return _RosParams(
        resolution=resolution,
        origin=(float(origin_values[0]), float(origin_values[1]), float(origin_values[2])),
        negate=bool(negate),
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode.lower(),
    )


# --------------------------------------------------------------------------- #
# Images (PGM decoded here, PNG through Pillow)
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class _Image:
    """Decoded pixels: ``colour`` is (H, W) grey or (H, W, 3) RGB, integer samples."""

    colour: np.ndarray
    maxval: int
    alpha: np.ndarray | None  # (H, W), same scale as colour, or None


def _image_kind(data: bytes) -> str | None:
    """``"png"``, ``"pnm"`` (any Netpbm magic) or None, from the first bytes."""
    if data.startswith(_PNG_MAGIC):
        return "png"
    if re.match(rb"P[1-6](?:[ \t\n\r\v\f#]|\Z)", data[:3]):
        return "pnm"
    return None


def _decode_image(data: bytes, kind: str, max_cells: int | None) -> _Image:
    if kind == "png":
        return _decode_png(data, max_cells)
    return _decode_pgm(data, max_cells)


def _pgm_token(data: bytes, pos: int, name: str) -> tuple[int, int]:
    """Read one header integer at ``pos`` (skipping whitespace and comments)."""
    n = len(data)
    while pos < n:
        c = data[pos : pos + 1]
        if c in _WHITESPACE:
            pos += 1
        elif c == b"#":
            nl = _NEWLINE.search(data, pos)
            pos = n if nl is None else nl.end()
        else:
            break
    if pos >= n:
        raise MapFileError(f"PGM header: the file ends before the {name}")
    start = pos
    while pos < n and data[pos : pos + 1] in _DIGITS:
        pos += 1
    if pos == start or (pos < n and data[pos : pos + 1] not in _WHITESPACE + b"#"):
        end = pos
        while end < n and end - start < 12 and data[end : end + 1] not in _WHITESPACE:
            end += 1
        raise MapFileError(
            f"PGM header: {name} must be a positive integer, "
            f"found {data[start:end].decode('latin-1')!r} "
            f"at byte {start}"
        )
    value = int(data[start:pos])
    return value, pos


def _decode_pgm(data: bytes, max_cells: int | None) -> _Image:
    """Decode a binary (P5) or plain (P2) PGM, checking its header against its data."""
    magic = data[:2]
    if magic not in (b"P2", b"P5"):
        names = {b"P1": "PBM", b"P3": "PPM", b"P4": "PBM", b"P6": "PPM"}
        raise MapFileError(
            f"Netpbm {names.get(magic, '?')} ({magic.decode()}) is not supported; "
            "only PGM P2 and P5 are"
        )
    width, pos = _pgm_token(data, 2, "width")
    height, pos = _pgm_token(data, pos, "height")
    maxval, pos = _pgm_token(data, pos, "maxval")
    if width < 1 or height < 1:
        raise MapFileError(f"PGM header: image size {width}x{height} has no pixels")
    if not 1 <= maxval <= 65535:
        raise MapFileError(f"PGM header: maxval {maxval} is outside 1..65535")
    # Exactly one whitespace character separates maxval from the raster
    # (a comment there, allowed by Netpbm, ends at its newline).
    if pos < len(data) and data[pos : pos + 1] == b"#":
        nl = _NEWLINE.search(data, pos)
        pos = len(data) if nl is None else nl.start()
    if pos >= len(data):
        raise MapFileError(
            f"PGM data: the file ends after the header; a {width}x{height} image has no pixels"
        )
    raster = memoryview(data)[pos + 1 :]
    _check_cells(height, width, max_cells)
    cells = width * height

    if magic == b"P5":
        bytes_per = 1 if maxval < 256 else 2
        expected = cells * bytes_per
        if len(raster) != expected:
            if bytes_per == 2 and len(raster) == cells:
                raise MapFileError(
                    f"PGM header: maxval {maxval} but the data holds 8-bit samples "
                    f"({len(raster)} bytes for {width}x{height} pixels; maxval > 255 needs "
                    "2 bytes per pixel)"
                )
            if bytes_per == 1 and len(raster) == 2 * cells:
                raise MapFileError(
                    f"PGM header: maxval {maxval} but the data holds 16-bit samples "
                    f"({len(raster)} bytes for {width}x{height} pixels)"
                )
            raise MapFileError(
                f"PGM data: a {width}x{height} image with maxval {maxval} needs {expected} "
                f"bytes of pixels, found {len(raster)}"
                + (" (truncated file?)" if len(raster) < expected else "")
            )
        dtype = np.uint8 if bytes_per == 1 else np.dtype(">u2")
        pixels = np.frombuffer(raster, dtype=dtype).reshape(height, width)
        if bytes_per == 2:
            pixels = pixels.astype(np.uint16)
    else:
        text = bytes(raster)
        bad = text.translate(None, _DIGITS + _WHITESPACE)
        if bad:
            where = text.find(bad[:1]) + pos + 1
            raise MapFileError(
                f"PGM data: plain (P2) samples must be decimal integers, found {bad[:1]!r} "
                f"at byte {where}"
            )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            values = np.fromstring(text, dtype=np.int64, sep=" ") if text.strip() else None
        found = 0 if values is None else values.size
        if found != cells:
            raise MapFileError(
                f"PGM data: a {width}x{height} image needs {cells} samples, found {found}"
            )
        assert values is not None
        pixels = values.reshape(height, width)
    top = int(pixels.max())
    if top > maxval:
        r, c = np.unravel_index(int(np.argmax(pixels)), pixels.shape)
        raise MapFileError(
            f"PGM data: sample {top} at row {r}, col {c} exceeds the header's maxval {maxval}"
        )
    if magic == b"P2":
        pixels = pixels.astype(np.uint8 if maxval < 256 else np.uint16)
    return _Image(colour=pixels, maxval=maxval, alpha=None)


def _decode_png(data: bytes, max_cells: int | None) -> _Image:
    """Decode a PNG with Pillow, checking the size from the IHDR chunk first."""
    # The IHDR chunk always comes first: 8-byte signature, length, b"IHDR", width, height.
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise MapFileError("PNG header: truncated or missing IHDR chunk")
    width, height = struct.unpack(">II", data[16:24])
    if width < 1 or height < 1:
        raise MapFileError(f"PNG header: image size {width}x{height} has no pixels")
    _check_cells(height, width, max_cells)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data), formats=["PNG"])
    except Image.DecompressionBombError as exc:
        raise MapFileError(f"PNG: {width}x{height} is too large to decode ({exc})") from None
    except Image.UnidentifiedImageError:
        raise MapFileError(
            f"PNG header: corrupt or truncated ({len(data)} bytes; the decoder cannot read "
            "the chunks that follow the signature)"
        ) from None
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        raise MapFileError(f"PNG header: corrupt or truncated ({exc})") from None
    with img:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                img.load()
        except Exception as exc:  # Pillow raises OSError, SyntaxError, zlib.error, ...
            raise MapFileError(
                f"PNG data: corrupt or truncated {width}x{height} image ({exc})"
            ) from None
        return _png_pixels(img)


def _png_pixels(img: Image.Image) -> _Image:
    mode = img.mode
    has_trns = "transparency" in img.info
    if mode in ("P", "PA"):
        img = img.convert("RGBA" if has_trns or mode == "PA" else "RGB")
    elif mode == "1":
        img = img.convert("L")
    elif mode in ("L", "RGB") and has_trns:
        img = img.convert("LA" if mode == "L" else "RGBA")
    mode = img.mode

    if mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img)
        if mode == "I":
            if arr.size and (int(arr.min()) < 0 or int(arr.max()) > 65535):
                raise MapFileError("PNG data: grey samples outside 0..65535")
            arr = arr.astype(np.uint16)
        return _Image(colour=arr.astype(np.uint16, copy=False), maxval=65535, alpha=None)
    if mode == "L":
        return _Image(colour=np.asarray(img), maxval=255, alpha=None)
    if mode == "LA":
        arr = np.asarray(img)
        return _Image(colour=arr[:, :, 0], maxval=255, alpha=arr[:, :, 1])
    if mode == "RGB":
        return _Image(colour=np.asarray(img), maxval=255, alpha=None)
    if mode == "RGBA":
        arr = np.asarray(img)
        return _Image(colour=arr[:, :, :3], maxval=255, alpha=arr[:, :, 3])
    raise MapFileError(f"PNG: unsupported pixel mode {mode!r}")


def _shade(image: _Image, with_alpha: bool) -> np.ndarray:
    """Brightness in [0, 1] as a fresh float64 array (the only float copy made).

    ``with_alpha`` averages the alpha channel in as a fourth channel, as nav2
    does in trinary mode.
    """
    colour = image.colour
    if colour.ndim == 2:
        shade = colour.astype(np.float64)
        if with_alpha and image.alpha is not None:
            # A grey pixel is R = G = B: (3 * grey + alpha) / 4.
            shade *= 3.0
            shade += image.alpha
            shade /= 4.0
    else:
        # Exact integer channel sum (4 * 65535 fits in uint32), then one float copy.
        total = colour[:, :, 0].astype(np.uint16 if image.maxval < 256 else np.uint32)
        total += colour[:, :, 1]
        total += colour[:, :, 2]
        averaged = with_alpha and image.alpha is not None
        if averaged:
            total += image.alpha
        shade = total.astype(np.float64)
        del total
        shade /= 4.0 if averaged else 3.0
    shade /= image.maxval
    return shade


def _opaque(image: _Image) -> np.ndarray | None:
    """Mask of fully opaque pixels, or None when the image has no alpha."""
    if image.alpha is None:
        return None
    return image.alpha == image.maxval


def _ros_occupancy(image: _Image, params: _RosParams, unknown: float) -> np.ndarray:
    """Apply nav2's loadMapFromFile pixel rules; values become value / 100."""
    mode = params.mode
    out = _shade(image, with_alpha=(mode == "trinary"))
    if mode == "raw":
        # occ_percent = std::round(shade * 255); negate is not used in raw mode.
        out *= 255.0
        out += 0.5
        np.floor(out, out=out)
        bad = (out < 0.0) | (out > 100.0)
        out /= 100.0
        np.copyto(out, unknown, where=bad)
        return out

    if not params.negate:
        np.subtract(1.0, out, out=out)  # occ = 1 - shade
    occupied = out > params.occupied_thresh
    free = out < params.free_thresh
    if mode == "trinary":
        out.fill(unknown)
        np.copyto(out, 1.0, where=occupied)
        np.copyto(out, 0.0, where=free)
        return out

    # scale: rint((occ - free) / (occupied - free) * 100) in the band.
    not_opaque = _opaque(image)
    out -= params.free_thresh
    out /= params.occupied_thresh - params.free_thresh
    out *= 100.0
    np.rint(out, out=out)
    np.copyto(out, 100.0, where=occupied)
    np.copyto(out, 0.0, where=free)
    out /= 100.0
    if not_opaque is not None:
        np.logical_not(not_opaque, out=not_opaque)
        np.copyto(out, unknown, where=not_opaque)
    return out


def _plain_image_occupancy(image: _Image, unknown: float) -> np.ndarray:
    """A bare picture: p = 1 - shade (dark is occupied); non-opaque pixels unknown."""
    out = _shade(image, with_alpha=False)
    np.subtract(1.0, out, out=out)
    opaque = _opaque(image)
    if opaque is not None:
        np.logical_not(opaque, out=opaque)
        np.copyto(out, unknown, where=opaque)
    return out


# --------------------------------------------------------------------------- #
# nav_msgs/OccupancyGrid as JSON
# --------------------------------------------------------------------------- #


def _json_number(obj: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in obj:
        if default is not None:
            return default
        raise MapFileError(f"OccupancyGrid JSON: missing '{where}.{key}'")
    value = obj[key]
    if not _is_number(value) or not math.isfinite(value):
        raise MapFileError(f"OccupancyGrid JSON: '{where}.{key}' must be a number, got {value!r}")
    return float(value)


def _json_object(obj: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    if key not in obj:
        raise MapFileError(f"OccupancyGrid JSON: missing '{where}{key}'")
    value = obj[key]
    if not isinstance(value, dict):
        raise MapFileError(f"OccupancyGrid JSON: '{where}{key}' must be an object")
    return value


def _read_occupancy_grid_json(data: bytes, unknown: float, max_cells: int | None) -> LoadedMap:
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise MapFileError(
            f"OccupancyGrid JSON: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    except json.JSONDecodeError as exc:
        raise MapFileError(
            f"OccupancyGrid JSON: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        ) from None
    except RecursionError:
        raise MapFileError("OccupancyGrid JSON: nested too deeply") from None
    if not isinstance(doc, dict):
        raise MapFileError("OccupancyGrid JSON: the top level must be an object")
    info = _json_object(doc, "info", "")
    sizes = {}
    for key in ("width", "height"):
        if key not in info:
            raise MapFileError(f"OccupancyGrid JSON: missing 'info.{key}'")
        value = info[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise MapFileError(
                f"OccupancyGrid JSON: 'info.{key}' must be a positive integer, got {value!r}"
            )
        sizes[key] = value
    width, height = sizes["width"], sizes["height"]
    resolution = _json_number(info, "resolution", "info")
    if resolution <= 0:
        raise MapFileError(
            f"OccupancyGrid JSON: 'info.resolution' must be positive, got {resolution}"
        )
    origin = _json_object(info, "origin", "info.")
    position = _json_object(origin, "position", "info.origin.")
    ox = _json_number(position, "x", "info.origin.position")
    oy = _json_number(position, "y", "info.origin.position")
    yaw = 0.0
    if "orientation" in origin:
        q = _json_object(origin, "orientation", "info.origin.")
        where = "info.origin.orientation"
        qx = _json_number(q, "x", where, 0.0)
        qy = _json_number(q, "y", where, 0.0)
        qz = _json_number(q, "z", where, 0.0)
        qw = _json_number(q, "w", where, 1.0)
        if abs(qx) > 1e-6 or abs(qy) > 1e-6:
            raise MapFileError(
                f"OccupancyGrid JSON: '{where}' is not a rotation about z "
                f"(x={qx}, y={qy}); only planar maps are supported"
            )
        yaw = math.remainder(2.0 * math.atan2(qz, qw), 2.0 * math.pi)

    if "data" not in doc:
        raise MapFileError("OccupancyGrid JSON: missing 'data'")
    values = doc["data"]
    if not isinstance(values, list):
        raise MapFileError("OccupancyGrid JSON: 'data' must be a list of integers")
    _check_cells(height, width, max_cells)
    if len(values) != width * height:
        raise MapFileError(
            f"OccupancyGrid JSON: 'data' has {len(values)} values but info.width x info.height "
            f"= {width} x {height} = {width * height}"
        )
    try:
        arr = np.array(values)
    except (ValueError, TypeError, OverflowError):
        arr = np.array(values, dtype=object)
    if arr.ndim != 1 or arr.dtype.kind not in "iu":
        bad = next(
            (i for i, v in enumerate(values) if isinstance(v, bool) or not isinstance(v, int)),
            None,
        )
        shown = f"data[{bad}] = {values[bad]!r}" if bad is not None else "a value"
        raise MapFileError(
            f"OccupancyGrid JSON: 'data' must hold integers in -1..100, {shown} is not one"
        )
    out_of_range = (arr < -1) | (arr > 100)
    if out_of_range.any():
        i = int(np.argmax(out_of_range))
        raise MapFileError(
            f"OccupancyGrid JSON: data[{i}] = {int(arr[i])} is outside -1..100 "
            f"(row {i // width} from the bottom, col {i % width})"
        )
    del out_of_range
    # Row-major from the origin cell (bottom row first): flip so row 0 is the top.
    grid = arr.reshape(height, width)[::-1]
    occupancy = grid.astype(np.float64)
    occupancy /= 100.0
    np.copyto(occupancy, unknown, where=grid < 0)
    return LoadedMap(occupancy, resolution, (ox, oy, yaw), "occupancy_grid_json")


# --------------------------------------------------------------------------- #
# Moving AI .map
# --------------------------------------------------------------------------- #

_MOVINGAI_LUT = np.full(256, 255, dtype=np.uint8)
for _ch in b".GS":
    _MOVINGAI_LUT[_ch] = 0
for _ch in b"@OTW":
    _MOVINGAI_LUT[_ch] = 1
del _ch


def _read_movingai(data: bytes, max_cells: int | None) -> LoadedMap:
    """Read a Moving AI benchmark grid (N. Sturtevant, IEEE TCIAIG 2012).

    ``.``, ``G``, ``S`` are free (p = 0); ``@``, ``O``, ``T``, ``W`` blocked (p = 1).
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
            if not words[1].isdigit() or int(words[1]) < 1:
                raise MapFileError(
                    f"line {i + 1}: {words[0]} must be a positive integer, found {words[1]!r}"
                )
            sizes[words[0]] = int(words[1])
            continue
        missing = [k for k in ("height", "width") if k not in sizes]
        expected = f"'{missing[0]} N'" if missing else "'map'"
        raise MapFileError(f"line {i + 1}: expected {expected}, found {show(i)!r}")
    for key in ("height", "width"):
        if key not in sizes:
            raise MapFileError(f"line {i + 1}: the header has no '{key}' line before 'map'")
    height, width = sizes["height"], sizes["width"]
    _check_cells(height, width, max_cells)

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
    classes = _MOVINGAI_LUT[chars]
    invalid = classes == 255
    if invalid.any():
        r, c = (int(v) for v in np.unravel_index(int(np.argmax(invalid)), invalid.shape))
        ch = chr(chars[r, c])
        raise MapFileError(
            f"line {map_line + 2 + r} (row {r}, col {c}): unknown character {ch!r}; "
            "expected one of . G S (free) or @ O T W (blocked)"
        )
    return LoadedMap(classes.astype(np.float64), None, None, "movingai")


# --------------------------------------------------------------------------- #
# NumPy .npy
# --------------------------------------------------------------------------- #


def _read_npy(data: bytes, max_cells: int | None) -> LoadedMap:
    fp = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fp)
        else:
            shape, _fortran, dtype = np.lib.format.read_array_header_2_0(fp)
    except Exception as exc:  # numpy raises ValueError, EOFError, SyntaxError, ...
        raise MapFileError(f".npy header: cannot be read ({exc})") from None
    if len(shape) != 2:
        raise MapFileError(f".npy: expected a 2-D array (rows, cols), got shape {shape}")
    height, width = (int(v) for v in shape)
    if height < 1 or width < 1:
        raise MapFileError(f".npy: the array of shape {shape} has no cells")
    if dtype.hasobject:
        raise MapFileError(
            ".npy: object arrays are not accepted (they need pickle); save a float, bool or "
            "integer array"
        )
    if dtype.kind not in "biuf":
        raise MapFileError(
            f".npy: dtype {dtype} is not supported; expected float in [0, 1], bool, or integers 0/1"
        )
    _check_cells(height, width, max_cells)
    fp.seek(0)
    try:
        arr = np.load(fp, allow_pickle=False)
    except Exception as exc:
        raise MapFileError(f".npy data: corrupt or truncated ({exc})") from None

    if arr.dtype.kind == "b":
        occupancy = arr.astype(np.float64, order="C")
    elif arr.dtype.kind in "iu":
        bad = (arr != 0) & (arr != 1)
        if bad.any():
            r, c = (int(v) for v in np.unravel_index(int(np.argmax(bad)), bad.shape))
            raise MapFileError(
                f".npy: an integer array must hold only 0 (free) and 1 (blocked); found "
                f"{arr[r, c]} at row {r}, col {c} (save probabilities as floats in [0, 1])"
            )
        occupancy = arr.astype(np.float64, order="C")
    else:
        occupancy = np.ascontiguousarray(arr, dtype=np.float64)
        finite = np.isfinite(occupancy)
        if not finite.all():
            r, c = (int(v) for v in np.unravel_index(int(np.argmin(finite)), finite.shape))
            raise MapFileError(f".npy: non-finite value {occupancy[r, c]} at row {r}, col {c}")
        del finite
        bad = (occupancy < 0.0) | (occupancy > 1.0)
        if bad.any():
            r, c = (int(v) for v in np.unravel_index(int(np.argmax(bad)), bad.shape))
            raise MapFileError(
                f".npy: value {occupancy[r, c]} at row {r}, col {c} is outside [0, 1] "
                "(values are occupancy probabilities)"
            )
    return LoadedMap(occupancy, None, None, "npy")


# --------------------------------------------------------------------------- #
# World frame helpers
# --------------------------------------------------------------------------- #


def _check_frame(height: int, resolution: float, origin: tuple[float, float, float]) -> None:
    if height < 1:
        raise ValueError(f"height must be positive, got {height}")
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"resolution must be positive, got {resolution}")
    if len(origin) < 2:
        raise ValueError("origin must be (x, y) or (x, y, yaw)")
    if len(origin) > 2 and origin[2] != 0:
        raise ValueError("non-zero yaw is not supported")


def cell_center(
    row: int,
    col: int,
    height: int,
    resolution: float,
    origin: tuple[float, float, float],
) -> tuple[float, float]:
    """World coordinates of a cell's centre, in ROS map_server's frame.

    ``origin`` is the lower-left corner of the bottom-left cell, x grows with
    ``col`` and y grows upward; rows count from the top, so
    ``x = ox + (col + 0.5) * res`` and ``y = oy + (height - row - 0.5) * res``.

    Parameters
    ----------
    row, col
        Cell indices, row 0 being the top row.
    height
        Number of rows in the map.
    resolution
        Metres per cell.
    origin
        ``(x, y, yaw)``; only ``yaw == 0`` is supported.

    Returns
    -------
    tuple of float
        ``(x, y)``.

    Raises
    ------
    ValueError
        If ``row`` is outside the map or the yaw is not zero.
    """
    _check_frame(height, resolution, origin)
    if not 0 <= row < height:
        raise ValueError(f"row {row} is outside the map's {height} rows")
    if col < 0:
        raise ValueError(f"col {col} is outside the map")
    return (
        float(origin[0]) + (col + 0.5) * resolution,
        float(origin[1]) + (height - row - 0.5) * resolution,
    )


def world_to_cell(
    x: float,
    y: float,
    height: int,
    resolution: float,
    origin: tuple[float, float, float],
    *,
    width: int | None = None,
) -> tuple[int, int]:
    """The ``(row, col)`` of the cell containing world point ``(x, y)``.

    Inverse of :func:`cell_center` (flooring): ``col = floor((x - ox) / res)``,
    ``row = height - 1 - floor((y - oy) / res)``. A cell owns its left and
    bottom edges.

    Parameters
    ----------
    x, y
        World point, metres.
    height
        Number of rows in the map.
    resolution
        Metres per cell.
    origin
        ``(x, y, yaw)``; only ``yaw == 0`` is supported.
    width
        Number of columns; when given, points right of the map are rejected
        too (without it only the left edge can be checked).

    Returns
    -------
    tuple of int
        ``(row, col)``, row 0 being the top row.

    Raises
    ------
    ValueError
        If the point is outside the map or the yaw is not zero.
    """
    _check_frame(height, resolution, origin)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"point ({x}, {y}) is not finite")
    col = math.floor((x - float(origin[0])) / resolution)
    up = math.floor((y - float(origin[1])) / resolution)
    row = height - 1 - up
    if not 0 <= row < height or col < 0 or (width is not None and col >= width):
        size = f"{width}x{height}" if width is not None else f"{height}-row"
        raise ValueError(f"point ({x}, {y}) is outside the {size} map")
    return row, col


def block_centers(
    blocks: np.ndarray,
    height: int,
    width: int,
    resolution: float,
    origin: tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of the centres of quadtree blocks, clipped to the map.

    A block ``(row, col, size)`` is the square of side ``size`` whose top-left
    cell is ``(row, col)``; on a map padded to a power-of-two square only its
    part inside the map, rows ``row .. min(row + size, height) - 1`` and columns
    ``col .. min(col + size, width) - 1``, is real. The centre returned is that
    real part's centre, so it always lies on the map:
    ``x = ox + (col + min(col + size, width)) / 2 * res`` and
    ``y = oy + (height - (row + min(row + size, height)) / 2) * res``.
    For a single cell this is exactly :func:`cell_center`.

    Parameters
    ----------
    blocks
        Integer array of shape ``(n, 3)``: row, col and size of each block, row
        0 being the top row.
    height, width
        Size of the map in cells.
    resolution
        Metres per cell.
    origin
        ``(x, y, yaw)``; only ``yaw == 0`` is supported.

    Returns
    -------
    tuple of ndarray
        ``(x, y)``, float64 arrays of length ``n``.

    Raises
    ------
    ValueError
        If the yaw is not zero, the array is not ``(n, 3)``, a size is not
        positive or a block's top-left cell is outside the map.
    """
    _check_frame(height, resolution, origin)
    if width < 1:
        raise ValueError(f"width must be positive, got {width}")
    blocks = np.asarray(blocks)
    if blocks.ndim != 2 or blocks.shape[1] != 3 or blocks.dtype.kind not in "iu":
        raise ValueError(f"blocks must be an integer array of shape (n, 3), got {blocks.shape}")
    rows, cols, sizes = (blocks[:, k].astype(np.int64) for k in range(3))
    bad = (sizes < 1) | (rows < 0) | (rows >= height) | (cols < 0) | (cols >= width)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"block {i} (row {rows[i]}, col {cols[i]}, size {sizes[i]}) does not start on "
            f"the {width}x{height} map"
        )
    col_end = np.minimum(cols + sizes, width)
    row_end = np.minimum(rows + sizes, height)
    x = float(origin[0]) + (cols + col_end) / 2.0 * resolution
    y = float(origin[1]) + (height - (rows + row_end) / 2.0) * resolution
    return x, y
