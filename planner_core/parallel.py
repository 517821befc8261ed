"""One lock for numba's parallel kernels (the per-map tables).

numba runs ``prange`` loops on its threading layer; the fallback layer,
workqueue, aborts the process when two Python threads launch parallel kernels
at once (``libgomp``, which makes numba use OpenMP instead, is missing from
slim container images). The service prepares maps in worker threads, so every
parallel kernel is launched under :data:`KERNEL_LOCK`. Preparing a map already
uses every core, so serialising two preparations costs nothing.
"""

from __future__ import annotations

import threading

__all__ = ["KERNEL_LOCK"]

KERNEL_LOCK = threading.Lock()
"""Held while a numba ``parallel=True`` kernel runs."""
