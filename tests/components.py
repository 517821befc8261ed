"""Real components the tests drive (redis-server, Chromium): found, or said missing in one line.

A missing component skips its tests with the one line that says what to
install, so a developer's partial run says what it left out (the summary
counts skips: ``-ra`` in ``pyproject.toml``). Under ``CI=true`` it fails the
run instead: a full run must never pass by skipping.
"""

from __future__ import annotations

import os
from typing import NoReturn

import pytest


def missing(component: str, install: str) -> NoReturn:
    """Skip (or fail, under ``CI=true``) because ``component`` is not on this machine."""
    reason = f"{component} is missing: {install}"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: a missing component fails the run)", pytrace=False)
    pytest.skip(reason)
