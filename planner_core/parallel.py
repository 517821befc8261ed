"""numba's parallel kernels (the per-map tables): a fork-safe layer, one at a time.

numba runs ``prange`` loops on a threading layer. OpenMP's (GNU libgomp, what
numba picks by default where it is installed) kills a process forked after
it ran, which breaks ``multiprocessing`` with fork and any server that forks
workers; so, unless ``NUMBA_THREADING_LAYER`` says otherwise, planner_core asks
for a fork-safe layer. Without TBB that is workqueue, which aborts the process
when two Python threads launch parallel kernels at once; the service prepares
maps in worker threads, so every parallel kernel runs under
:data:`KERNEL_LOCK`. Preparing a map already uses every core, so serialising
two preparations costs nothing.
"""

from __future__ import annotations

import os
import threading

import numba

__all__ = ["KERNEL_LOCK"]

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "forksafe"

KERNEL_LOCK = threading.Lock()
"""Held while a numba ``parallel=True`` kernel runs."""
