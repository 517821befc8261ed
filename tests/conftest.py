"""Compile the planner's kernels once before the test processes start, when numba's cache is empty.

On a fresh clone every test process (pytest-xdist's, and each service's
planner processes) would otherwise compile the same kernels at the same time,
a minute of CPU each on 2 cores. The warm-up is the container image's
(``python -m app.worker.warmup``); with a warm cache this hook does nothing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def numba_cache() -> Path:
    """Where numba keeps the planner's compiled kernels (beside its sources by default)."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or ROOT / "planner_core" / "__pycache__")


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller did it
        return
    cache = numba_cache()
    if cache.is_dir() and any(cache.rglob("*.nbi")):
        return
    subprocess.run([sys.executable, "-m", "app.worker.warmup"], cwd=ROOT, check=True)


LONGEST_FIRST = (
    "test_service_workers.py",
    "test_container_commands.py",
    "test_cli.py",
    "test_client.py",
    "test_fuzz.py",
    "test_service_store.py",
    "test_viewer.py",
    "test_startup.py",
    "test_core_anytime.py",
    "test_hostile_inputs.py",
    "test_service_infeasible.py",
    "test_service_follow.py",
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
