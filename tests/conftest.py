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
