"""Compile the planner's kernels into numba's cache: ``python -m app.warmup``.

numba compiles on first call and keeps the machine code in
``NUMBA_CACHE_DIR``. Every planner process warms up before it takes jobs
(:func:`app.workers.warm_up`); the container image runs this module at build
time, so a container on a CPU like the builder's starts warm.
"""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

from app.prepared import PreparedFiles
from app.workers import warm_up

log = logging.getLogger("qtree.warmup")


def main() -> None:
    """Run the planner processes' warm-up once, in a scratch folder."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    began = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="qtree-warmup-") as scratch:
        warm_up(PreparedFiles(Path(scratch)))
    log.info("planner kernels compiled in %.1f s", time.monotonic() - began)


if __name__ == "__main__":
    main()
