"""The one set of number parsers: file headers, map metadata and request parameters.

Python's ``int()`` and ``float()`` accept more than a number field should
(non-ASCII digits such as ``'٣'``, over 4300 digits raise instead of parse,
``'inf'``, ``'nan'``, booleans as 0 and 1), so every number read from an
input goes through these, and anything else is an :class:`InvalidValueError`
naming the field: never an exception a caller did not expect.
"""

from __future__ import annotations

import math
import re

from mapio.errors import InvalidValueError, excerpt

__all__ = [
    "MAX_INT_DIGITS",
    "NATURAL_PATTERN",
    "NUMBER_PATTERN",
    "checked_float",
    "checked_int",
    "list_pattern",
    "parse_float",
    "parse_int",
]

MAX_INT_DIGITS = 18
"""Digits an integer field may have: every such value fits in int64."""

NATURAL_PATTERN = rf"[0-9]{{1,{MAX_INT_DIGITS}}}"
"""A regular expression for what :func:`parse_int` reads without a sign (for patterns that
refuse a request's text early, such as OpenAPI's)."""

NUMBER_PATTERN = r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,4})?"
"""A regular expression for what :func:`parse_float` reads."""

_INT = re.compile(rf"[+-]?{NATURAL_PATTERN}")
_FLOAT = re.compile(NUMBER_PATTERN)
_MAX_FLOAT_CHARS = 64


def list_pattern(item: str, count: int) -> str:
    """A regular expression for a whole text of ``count`` items joined by commas (spaces
    around them allowed): ``row,col`` is ``list_pattern(NATURAL_PATTERN, 2)``."""
    return rf"^\s*{item}(?:\s*,\s*{item}){{{count - 1}}}\s*$"


def _shown(number: float) -> str:
    """An integer in full (``:g`` would round 4294967296 to 4.29497e+09), a float by ``:g``."""
    return str(number) if isinstance(number, int) else f"{number:g}"


def _in_range(
    value: float, field: str, what: str, minimum: float | None, maximum: float | None
) -> None:
    below = minimum is not None and value < minimum
    above = maximum is not None and value > maximum
    if minimum is not None and maximum is not None and (below or above):
        raise InvalidValueError(
            field, f"{what} must be in [{_shown(minimum)}, {_shown(maximum)}], got {_shown(value)}"
        )
    if minimum is not None and below:
        raise InvalidValueError(
            field, f"{what} must be at least {_shown(minimum)}, got {_shown(value)}"
        )
    if maximum is not None and above:
        raise InvalidValueError(
            field, f"{what} must be at most {_shown(maximum)}, got {_shown(value)}"
        )


def parse_int(
    text: str | bytes,
    field: str,
    *,
    what: str | None = None,
    minimum: int | None = None,
    maximum: int | None = None,
) -> int:
    """An integer written in ASCII decimal digits (an optional sign), in range.

    Parameters
    ----------
    text : str or bytes
        The characters as the input has them (surrounding whitespace is
        allowed).
    field : str
        The input the number belongs to, named by the error.
    what : str, optional
        How the message names the number (default: ``field``).
    minimum, maximum : int, optional
        Inclusive bounds.

    Raises
    ------
    InvalidValueError
        If it is not such an integer or is out of range.
    """
    what = what or field
    if isinstance(text, bytes):
        text = text.decode("latin-1")
    stripped = text.strip()
    if not _INT.fullmatch(stripped):
        raise InvalidValueError(
            field,
            f"{what} must be an integer of at most {MAX_INT_DIGITS} decimal digits, "
            f"got {excerpt(text)}",
        )
    value = int(stripped)
    _in_range(value, field, what, minimum, maximum)
    return value


def parse_float(
    text: str | bytes,
    field: str,
    *,
    what: str | None = None,
    minimum: float | None = None,
    maximum: float | None = None,
) -> float:
    """A finite decimal number (``12``, ``-0.5``, ``1e-3``), in range.

    ``inf``, ``nan``, hexadecimal and non-ASCII digits are refused.

    Raises
    ------
    InvalidValueError
        If it is not such a number, is not finite or is out of range.
    """
    what = what or field
    if isinstance(text, bytes):
        text = text.decode("latin-1")
    stripped = text.strip()
    if stripped.lower().lstrip("+-") in ("inf", "infinity", "nan"):
        raise InvalidValueError(field, f"{what} must be finite, got {excerpt(text)}")
    if len(stripped) > _MAX_FLOAT_CHARS or not _FLOAT.fullmatch(stripped):
        raise InvalidValueError(field, f"{what} must be a decimal number, got {excerpt(text)}")
    value = float(stripped)
    if not math.isfinite(value):
        raise InvalidValueError(field, f"{what} must be finite, got {excerpt(text)}")
    _in_range(value, field, what, minimum, maximum)
    return value


def checked_int(
    value: object,
    field: str,
    *,
    what: str | None = None,
    minimum: int | None = None,
    maximum: int | None = None,
) -> int:
    """An integer already decoded (from JSON or YAML): a real int, not a bool, in range."""
    what = what or field
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidValueError(field, f"{what} must be an integer, got {excerpt(value)}")
    if abs(value) >= 10**MAX_INT_DIGITS:
        raise InvalidValueError(field, f"{what} has more than {MAX_INT_DIGITS} digits")
    _in_range(value, field, what, minimum, maximum)
    return value


def checked_float(
    value: object,
    field: str,
    *,
    what: str | None = None,
    minimum: float | None = None,
    maximum: float | None = None,
    text_allowed: bool = False,
) -> float:
    """A number already decoded: an int or a float (not a bool), finite, in range.

    With ``text_allowed``, a string holding a decimal number is read with
    :func:`parse_float` (YAML leaves ``1e-05`` and quoted numbers as strings).
    """
    what = what or field
    if text_allowed and isinstance(value, str):
        return parse_float(value, field, what=what, minimum=minimum, maximum=maximum)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidValueError(field, f"{what} must be a number, got {excerpt(value)}")
    if isinstance(value, int) and abs(value) >= 10**MAX_INT_DIGITS:
        raise InvalidValueError(field, f"{what} has more than {MAX_INT_DIGITS} digits")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidValueError(field, f"{what} must be finite, got {excerpt(value)}")
    _in_range(number, field, what, minimum, maximum)
    return number
