"""Warm-up: compile every numba kernel a plan or a stream uses, before the first client.

numba compiles on first call (and keeps the machine code in
``NUMBA_CACHE_DIR``); one whole anytime stream and one-shot plans on the demo
map call every kernel planning uses. The service runs this at start, off the
event loop; the container image runs it at build time (``python -m
app.warmup``), so a container starts warm where its CPU matches the
builder's.
"""

from __future__ import annotations

import logging
import time

from app.demo import demo_occupancy
from planner_core import AnytimePlanner, PlanningMap, PlanningProblem, plan, prepare_map

log = logging.getLogger("qtree.warmup")


def warm_up(pmap: PlanningMap) -> None:
    """Plan on ``pmap`` the ways the service does: a whole stream, T_beta and T_W."""
    corners = PlanningProblem((0, 0), (pmap.grid.height - 1, pmap.grid.width - 1))
    for _ in AnytimePlanner(pmap, corners).refinements():
        pass
    beta = float(pmap.thresholds.sorted_finite[0]) if pmap.thresholds.sorted_finite.size else 1.0
    plan(pmap, corners, beta=beta)
    plan(pmap, corners)


def main() -> None:
    """Compile the kernels into numba's cache (the image build runs this)."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    began = time.monotonic()
    warm_up(prepare_map(demo_occupancy()))
    log.info("planner kernels compiled in %.1f s", time.monotonic() - began)


if __name__ == "__main__":
    main()
