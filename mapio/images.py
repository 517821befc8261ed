"""Images: PGM (P2, P5) decoded here, PNG through Pillow after a structural check.

An image is returned as integer samples (:class:`Image`): grey or RGB, with
its alpha when it has one. Both decoders check the header's size against the
caller's cell limit before any pixel is decoded, and refuse a file whose data
does not hold every pixel the header announces (a truncated PNG would
otherwise decode with its missing rows black, i.e. occupied).
"""

from __future__ import annotations

import io
import re
import struct
import warnings
import zlib
from dataclasses import dataclass

import numpy as np
from PIL import Image as PILImage

from mapio.errors import MapFileError, MapTooLargeError, excerpt
from mapio.parsers import parse_int

__all__ = [
    "Image",
    "check_cells",
    "decode_image",
    "image_kind",
    "plain_image_occupancy",
    "shade",
]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_WHITESPACE = b" \t\n\r\v\f"
_DIGITS = b"0123456789"
_NEWLINE = re.compile(rb"[\r\n]")
# PNG colour types -> samples per pixel.
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
# Adam7 passes: (first row, first col, row step, col step).
_ADAM7 = (
    (0, 0, 8, 8),
    (0, 4, 8, 8),
    (4, 0, 8, 4),
    (0, 2, 4, 4),
    (2, 0, 4, 2),
    (0, 1, 2, 2),
    (1, 0, 2, 1),
)


def check_cells(height: int, width: int, max_cells: int | None) -> None:
    """Refuse a map over the cell limit, from its announced size."""
    if max_cells is not None and height * width > max_cells:
        raise MapTooLargeError(height, width, max_cells)


@dataclass(frozen=True)
class Image:
    """Decoded pixels: ``colour`` is (H, W) grey or (H, W, 3) RGB, integer samples."""

    colour: np.ndarray
    maxval: int
    alpha: np.ndarray | None  # (H, W), same scale as colour, or None

    def opaque(self) -> np.ndarray | None:
        """Mask of fully opaque pixels, or None when the image has no alpha."""
        if self.alpha is None:
            return None
        return self.alpha == self.maxval


def image_kind(data: bytes) -> str | None:
    """``"png"``, ``"pnm"`` (any Netpbm magic) or None, from the first bytes."""
    if data.startswith(PNG_MAGIC):
        return "png"
    if re.match(rb"P[1-6](?:[ \t\n\r\v\f#]|\Z)", data[:3]):
        return "pnm"
    return None


def decode_image(data: bytes, kind: str, max_cells: int | None) -> Image:
    """Decode a PNG or a PGM (``kind`` from :func:`image_kind`)."""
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
    value = parse_int(data[start:pos], "file", what=f"PGM header: {name} (at byte {start})")
    return value, pos


def _decode_pgm(data: bytes, max_cells: int | None) -> Image:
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
    check_cells(height, width, max_cells)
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
        longest = max((len(token) for token in text.split()), default=0)
        if longest > 5:  # maxval <= 65535: no sample has more digits
            raise MapFileError(f"PGM data: a plain (P2) sample of {longest} digits")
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
    return Image(colour=pixels, maxval=maxval, alpha=None)


def _png_raw_size(width: int, height: int, bit_depth: int, channels: int, interlaced: bool) -> int:
    """Bytes of filtered scanlines a PNG's IDAT stream inflates to."""

    def scanlines(w: int, h: int) -> int:
        return 0 if w == 0 or h == 0 else h * (1 + (w * channels * bit_depth + 7) // 8)

    if not interlaced:
        return scanlines(width, height)
    return sum(scanlines(-(-(width - c) // dc), -(-(height - r) // dr)) for r, c, dr, dc in _ADAM7)


def _check_png_data(data: bytes, width: int, height: int) -> None:
    """Walk a PNG's chunks and inflate its IDAT stream: every scanline there, or a MapFileError.

    Pillow decodes a PNG whose compressed data stops early without an error,
    leaving the missing rows zero (black: occupied). Inflating the stream here
    (bounded by the size the header announces) tells a whole image from a cut
    one, whatever Pillow does.
    """
    bit_depth, colour_type, _, _, interlace = struct.unpack(">BBBBB", data[24:29])
    channels = _PNG_CHANNELS.get(colour_type)
    if channels is None:
        raise MapFileError(f"PNG header: unknown colour type {colour_type}")
    expected = _png_raw_size(width, height, bit_depth, channels, interlace == 1)
    inflate = zlib.decompressobj()
    inflated = 0
    pos = 8
    ended = False
    while pos + 8 <= len(data) and inflated < expected:
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if pos + 12 + length > len(data):
            break
        if kind == b"IDAT":
            pending = inflate.unconsumed_tail + data[pos + 8 : pos + 8 + length]
            try:
                inflated += len(inflate.decompress(pending, expected - inflated))
            except zlib.error as exc:
                raise MapFileError(f"PNG data: corrupt compressed data ({exc})") from None
        elif kind == b"IEND":
            ended = True
            break
        pos += 12 + length
    if inflated < expected:
        raise MapFileError(
            f"PNG data: truncated {width}x{height} image: its compressed data inflates to "
            f"{inflated} of the {expected} bytes the header announces"
            + ("" if ended else ", and the file ends before its IEND chunk")
        )


def _decode_png(data: bytes, max_cells: int | None) -> Image:
    """Decode a PNG with Pillow, checking the size from the IHDR chunk first."""
    # The IHDR chunk always comes first: 8-byte signature, length, b"IHDR", width, height.
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise MapFileError("PNG header: truncated or missing IHDR chunk")
    width, height = struct.unpack(">II", data[16:24])
    if width < 1 or height < 1:
        raise MapFileError(f"PNG header: image size {width}x{height} has no pixels")
    check_cells(height, width, max_cells)
    _check_png_data(data, width, height)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PILImage.DecompressionBombWarning)
            img = PILImage.open(io.BytesIO(data), formats=["PNG"])
    except PILImage.DecompressionBombError as exc:
        raise MapFileError(f"PNG: {width}x{height} is too large to decode ({exc})") from None
    except PILImage.UnidentifiedImageError:
        raise MapFileError(
            f"PNG header: corrupt or truncated ({len(data)} bytes; the decoder cannot read "
            "the chunks that follow the signature)"
        ) from None
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        raise MapFileError(f"PNG header: corrupt or truncated ({excerpt(str(exc))})") from None
    with img:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", PILImage.DecompressionBombWarning)
                img.load()
        except Exception as exc:  # Pillow raises OSError, SyntaxError, zlib.error, ...
            raise MapFileError(
                f"PNG data: corrupt or truncated {width}x{height} image ({excerpt(str(exc))})"
            ) from None
        return _png_pixels(img)


def _png_pixels(img: PILImage.Image) -> Image:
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
        return Image(colour=arr.astype(np.uint16, copy=False), maxval=65535, alpha=None)
    if mode == "L":
        return Image(colour=np.asarray(img), maxval=255, alpha=None)
    if mode == "LA":
        arr = np.asarray(img)
        return Image(colour=arr[:, :, 0], maxval=255, alpha=arr[:, :, 1])
    if mode == "RGB":
        return Image(colour=np.asarray(img), maxval=255, alpha=None)
    if mode == "RGBA":
        arr = np.asarray(img)
        return Image(colour=arr[:, :, :3], maxval=255, alpha=arr[:, :, 3])
    raise MapFileError(f"PNG: unsupported pixel mode {mode!r}")


def shade(image: Image, with_alpha: bool) -> np.ndarray:
    """Brightness in [0, 1] as a fresh float64 array (the only float copy made).

    ``with_alpha`` averages the alpha channel in as a fourth channel, as nav2
    does in trinary mode.
    """
    colour = image.colour
    if colour.ndim == 2:
        out = colour.astype(np.float64)
        if with_alpha and image.alpha is not None:
            # A grey pixel is R = G = B: (3 * grey + alpha) / 4.
            out *= 3.0
            out += image.alpha
            out /= 4.0
    else:
        # Exact integer channel sum (4 * 65535 fits in uint32), then one float copy.
        total = colour[:, :, 0].astype(np.uint16 if image.maxval < 256 else np.uint32)
        total += colour[:, :, 1]
        total += colour[:, :, 2]
        averaged = with_alpha and image.alpha is not None
        if averaged:
            total += image.alpha
        out = total.astype(np.float64)
        del total
        out /= 4.0 if averaged else 3.0
    out /= image.maxval
    return out


def plain_image_occupancy(image: Image, unknown: float) -> np.ndarray:
    """A bare picture: p = 1 - shade (dark is occupied); non-opaque pixels unknown."""
    out = shade(image, with_alpha=False)
    np.subtract(1.0, out, out=out)
    opaque = image.opaque()
    if opaque is not None:
        np.logical_not(opaque, out=opaque)
        np.copyto(out, unknown, where=opaque)
    return out
