"""Atomic writes: a file or a folder of files appears whole, or not at all.

Everything the service writes to disk (a stored map, a prepared map, its
cost tables, its picture) goes through these functions, with one rule:
write under a hidden temporary name beside the target, fsync what was
written, rename into place, fsync the parent folder. A process killed at
any point leaves the old state or the new one, plus at most a hidden
temporary entry (``.name.<random>.tmp``), which readers skip and owners
sweep at start. A disk without room raises :class:`DiskFullError`, after the
temporary entry is removed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
from collections.abc import Callable, Generator, Iterator, Mapping
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "DiskFullError",
    "Writer",
    "is_temporary",
    "write_file",
    "write_folder",
    "writing_folder",
]


class DiskFullError(OSError):
    """A write found no room on its disk (ENOSPC, or a quota); nothing of it was left."""

    def __init__(self, path: Path) -> None:
        super().__init__(errno.ENOSPC, "no space left on the service's disk", str(path))


@contextlib.contextmanager
def _room_for(path: Path) -> Iterator[None]:
    """A full disk or quota as :class:`DiskFullError` (the caller has cleaned up)."""
    try:
        yield
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFullError(path) from exc
        raise


Writer = Callable[[BinaryIO], object]
"""Writes one file's content into an open binary file."""


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")


def is_temporary(name: str) -> bool:
    """Whether a folder entry is another writer's work in progress (or a leftover of one)."""
    return name.startswith(".")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write(path: Path, content: bytes | memoryview | Writer) -> None:
    with open(path, "wb") as file:
        if callable(content):
            content(file)
        else:
            file.write(content)
        file.flush()
        os.fsync(file.fileno())


def write_file(path: Path, content: bytes | memoryview | Writer) -> None:
    """Write one file atomically, replacing what was there."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = _temporary(path)
    with _room_for(path):
        try:
            _write(temporary, content)
            temporary.replace(path)
        except BaseException:
            temporary.unlink(missing_ok=True)
            raise
        _fsync_dir(path.parent)


def write_folder(
    folder: Path, contents: Mapping[str, bytes | Writer], *, exist_ok: bool = False
) -> bool:
    """Write a folder of files atomically; whether this call made it.

    Parameters
    ----------
    folder : Path
        The folder to create; its parent is created if missing.
    contents : mapping of str to bytes or Writer
        Each file's name and content.
    exist_ok : bool
        When ``folder`` exists already (another process wrote the same
        content first), keep it and return False; otherwise raise
        :class:`FileExistsError`.
    """
    steps = writing_folder(folder, contents, exist_ok=exist_ok)
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def writing_folder(
    folder: Path, contents: Mapping[str, bytes | Writer], *, exist_ok: bool = False
) -> Generator[None, None, bool]:
    """:func:`write_folder` a file at a time: a step after each file is written, so a caller
    can do other work between them. Closed before its end, it leaves nothing behind."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    temporary = _temporary(folder)
    with _room_for(folder):
        temporary.mkdir()
        try:
            for name, content in contents.items():
                _write(temporary / name, content)
                yield
            _fsync_dir(temporary)
            try:
                temporary.rename(folder)
            except OSError:
                if not folder.is_dir():
                    raise
                if not exist_ok:
                    raise FileExistsError(folder) from None
                shutil.rmtree(temporary, ignore_errors=True)
                return False
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise
        _fsync_dir(folder.parent)
    return True
