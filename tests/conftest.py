"""Compile the planner's kernels once, when numba's cache is empty, beside the first tests.

On a fresh clone every test process (pytest-xdist's, and each service's
planner processes) would otherwise compile the same kernels at the same time,
a minute of CPU each on 2 cores. The warm-up is the container image's
(``python -m app.worker.warmup``); with a warm cache these hooks do nothing.
It runs in the background from the start, and each test waits for it before its
fixtures, but for the files that compile into a cache of their own
(``OWN_CACHE``): they use the second core meanwhile, where they used to wait.
"""

from __future__ import annotations

import functools
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def numba_cache() -> Path:
    """Where numba keeps the planner's compiled kernels (beside its sources by default)."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or ROOT / "planner_core" / "__pycache__")


WARM_UP_MARKER = "QTREE_TESTS_WARM_UP_MARKER"
"""The environment variable naming the file where the warm-up writes its exit code (set
by the controller, so its test processes inherit it; unset when the cache was warm)."""

OWN_CACHE = frozenset({"test_container_commands.py"})
"""Test files that compile into a ``NUMBA_CACHE_DIR`` of their own: they need no warm-up."""

WARM_UP_TIMEOUT_S = 900


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller did it
        return
    cache = numba_cache()
    if cache.is_dir() and any(cache.rglob("*.nbi")):
        return
    marker = Path(tempfile.mkdtemp(prefix="qtree-warm-up-")) / "exit-code"
    python, exit_code = shlex.quote(sys.executable), shlex.quote(str(marker))
    command = f"{python} -m app.worker.warmup; echo $? > {exit_code}"
    config.stash[_warm_up] = subprocess.Popen(["sh", "-c", command], cwd=ROOT)
    os.environ[WARM_UP_MARKER] = str(marker)


def pytest_unconfigure(config: pytest.Config) -> None:
    if (warm_up := config.stash.get(_warm_up, None)) is not None:
        warm_up.wait()  # a run of OWN_CACHE tests alone leaves no compile behind


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Before a test's fixtures start services that would compile on their own."""
    if item.path.name not in OWN_CACHE and (failure := _warm_up_failure()) is not None:
        pytest.fail(failure, pytrace=False)


_warm_up = pytest.StashKey[subprocess.Popen]()


@functools.cache
def _warm_up_failure() -> str | None:
    """Wait for the warm-up (once per process); why it failed, or None."""
    if (path := os.environ.get(WARM_UP_MARKER)) is None:
        return None
    marker = Path(path)
    deadline = time.monotonic() + WARM_UP_TIMEOUT_S
    while not marker.exists() or not marker.read_text().strip():
        if time.monotonic() > deadline:
            return f"python -m app.worker.warmup wrote no exit code in {WARM_UP_TIMEOUT_S} s"
        time.sleep(0.2)
    code = marker.read_text().strip()
    return None if code == "0" else f"python -m app.worker.warmup failed (exit code {code})"


LONGEST_FIRST = (
    "test_service_workers.py",
    "test_container_commands.py",
    "test_cli.py",
    "test_client.py",
    "test_service_store.py",
    "test_fuzz.py",
    "test_viewer.py",
    "test_hostile_inputs.py",
    "test_service_follow.py",
    "test_service_plans.py",
    "test_service_formats.py",
    "test_service_infeasible.py",
)
"""The test files that take longest (``pytest --durations=0``, summed per file), longest
first. pytest-xdist hands files out in collection order (``--dist loadfile
--no-loadscope-reorder``; by default it would put the files with most tests first, and
these hold few): started first, they run beside each other and the short files fill the
gaps at the end, instead of one long file running alone after the rest."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        name = item.path.name
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: each file's tests keep their order
