"""The abstraction: the leaves of a tree T_beta with their costs, for drawing."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response

from app.deps import CostQueryDep, EntryDep
from app.problems import INPUT_ERRORS, planner_inputs
from app.schemas import Abstraction, AbstractionColumns, Beta, clean_cost
from app.store import MapEntry
from planner_core import CostParameters

router = APIRouter(tags=["plans"], responses=INPUT_ERRORS)

LeafFormat = Literal["objects", "columns"]


def _abstraction_json(
    entry: MapEntry, beta: float | None, params: CostParameters, leaf_format: LeafFormat
) -> bytes:
    with planner_inputs("query"):
        leaves = entry.pmap.leaves(beta)
    costs = entry.costs(params)
    rows, cols, sizes = entry.pmap.blocks(leaves)
    columns = {
        "row": rows.tolist(),
        "col": cols.tolist(),
        "size": sizes.tolist(),
        "cost": [clean_cost(cost) for cost in costs.cost(leaves).tolist()],
        "obstacle": costs.obstacle(leaves).tolist(),
    }
    document: dict[str, Any] = {
        "beta": beta,
        "vertices": int(leaves.size),
        "compression": leaves.size / entry.pmap.grid.real_cells,
    }
    if leaf_format == "columns":
        document["columns"] = columns
    else:
        names = tuple(columns)
        document["leaves"] = [
            dict(zip(names, leaf, strict=True)) for leaf in zip(*columns.values(), strict=True)
        ]
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode()


@router.get(
    "/maps/{map_id}/abstraction",
    response_model=Abstraction | AbstractionColumns,
    responses={
        200: {
            "description": "**Abstraction** (leaf objects), or **AbstractionColumns** with "
            "`format=columns`."
        }
    },
)
def abstraction(
    entry: EntryDep,
    params: CostQueryDep,
    beta: Annotated[
        Beta | None, Query(description="The tree's beta (> 0); absent: the finest tree T_W.")
    ] = None,
    leaf_format: Annotated[
        LeafFormat,
        Query(
            alias="format",
            description="`objects`: a list of leaf objects (**Abstraction**); `columns`: one "
            "list per field (**AbstractionColumns**), about half the bytes.",
        ),
    ] = "objects",
) -> Response:
    """The leaves of T_beta with their block costs and epsilon-obstacle flags, for drawing."""
    document = _abstraction_json(entry, beta, params, leaf_format)
    return Response(document, media_type="application/json")
