"""Faults injected where no real one can be made on demand: a disk that fills up."""

from __future__ import annotations

import errno
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from unittest import mock

from app import files


@contextmanager
def full_disk() -> Iterator[None]:
    """Every write through :mod:`app.files` stops half way with ENOSPC, as on a full disk."""

    def half_then_full(path: Path, content: object) -> None:
        with open(path, "wb") as file:
            file.write(b"\x93NUMPY half written")
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    with mock.patch.object(files, "_write", half_then_full):
        yield
