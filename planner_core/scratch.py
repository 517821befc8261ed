"""Scratch space kept between searches: label arrays are costly to touch the first time.

A search labels vertices in arrays as large as the map, zero meaning "no
label", so a fresh array needs no fill; but its pages are faulted in as the
search first touches them, which on a 2048^2 map costs a large part of a
10 ms search. Searches therefore reset what they touched when they end and
leave their arrays here for the next search on a map of the same shape, up
to :data:`MAX_BYTES`. A service drops them when it goes idle
(:func:`release_scratch`).
"""

from __future__ import annotations

import threading
from typing import Protocol, TypeVar

__all__ = ["MAX_BYTES", "Scratch", "give_back", "release_scratch", "take"]

MAX_BYTES = 256 << 20
"""Scratch kept between searches, in bytes (a 2048^2 map's T_W search needs 64 MiB)."""


class Scratch(Protocol):
    """Arrays one search uses, reset to all-unset before they are given back."""

    @property
    def nbytes(self) -> int: ...


S = TypeVar("S", bound=Scratch)

_kept: list[tuple[tuple[type, object], Scratch]] = []
_lock = threading.Lock()


def take(kind: type[S], key: object) -> S | None:
    """A kept scratch of this kind for this key (a map's shape or layout), or None."""
    with _lock:
        for k, (held, scratch) in enumerate(_kept):
            if held == (kind, key):
                del _kept[k]
                return scratch  # type: ignore[return-value]
    return None


def give_back(kind: type[S], key: object, scratch: S) -> None:
    """Keep a scratch, reset, for the next search; the least recently given go past the cap."""
    if scratch.nbytes > MAX_BYTES:
        return
    with _lock:
        _kept.insert(0, ((kind, key), scratch))
        held = 0
        for k, (_, kept) in enumerate(_kept):
            held += kept.nbytes
            if held > MAX_BYTES:
                del _kept[k:]
                break


def release_scratch() -> None:
    """Drop every kept scratch (their memory goes back to the system)."""
    with _lock:
        _kept.clear()
