"""The abstraction: the leaves of a tree T_beta with their costs, for drawing."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Query, Response

from app.deps import CostQueryDep, EntryDep
from app.problems import INPUT_ERRORS, planner_inputs
from app.schemas import Abstraction, Beta, clean_cost
from app.store import MapEntry
from planner_core import CostParameters

router = APIRouter(tags=["plans"], responses=INPUT_ERRORS)


def _abstraction_json(entry: MapEntry, beta: float | None, params: CostParameters) -> bytes:
    with planner_inputs("query"):
        leaves = entry.pmap.leaves(beta)
    costs = entry.costs(params)
    rows, cols, sizes = entry.pmap.blocks(leaves)
    document = {
        "beta": beta,
        "vertices": int(leaves.size),
        "compression": leaves.size / entry.pmap.grid.real_cells,
        "leaves": [
            {"row": r, "col": c, "size": s, "cost": cost, "obstacle": obstacle}
            for r, c, s, cost, obstacle in zip(
                rows.tolist(),
                cols.tolist(),
                sizes.tolist(),
                map(clean_cost, costs.cost(leaves).tolist()),
                costs.obstacle(leaves).tolist(),
                strict=True,
            )
        ],
    }
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode()


@router.get(
    "/maps/{map_id}/abstraction",
    response_model=Abstraction,
)
def abstraction(
    entry: EntryDep,
    params: CostQueryDep,
    beta: Annotated[
        Beta | None, Query(description="The tree's beta (> 0); absent: the finest tree T_W.")
    ] = None,
) -> Response:
    """The leaves of T_beta with their block costs and epsilon-obstacle flags, for drawing."""
    return Response(_abstraction_json(entry, beta, params), media_type="application/json")
