"""Atomic writes: a file or a folder of files appears whole, or not at all.

Everything the service writes to disk (a stored map, a prepared map, its
cost tables, its picture) goes through these two functions, with one rule:
write under a hidden temporary name beside the target, fsync what was
written, rename into place, fsync the parent folder. A process killed at
any point leaves the old state or the new one, plus at most a hidden
temporary entry (``.name.<random>.tmp``), which readers skip and owners
sweep at start.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import BinaryIO

__all__ = ["Writer", "is_temporary", "write_file", "write_folder"]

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
    folder.parent.mkdir(parents=True, exist_ok=True)
    temporary = _temporary(folder)
    temporary.mkdir()
    try:
        for name, content in contents.items():
            _write(temporary / name, content)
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
