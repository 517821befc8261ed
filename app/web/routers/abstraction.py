"""The abstraction: the leaves of a tree T_beta with their costs, for drawing."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from app.errors import InputError
from app.inputs import require_grid
from app.protocol import AbstractionJob
from app.schemas import Abstraction, AbstractionColumns, Beta
from app.web.deps import CostQueryDep, MapRecordDep, PlanningDep, SettingsDep
from app.web.problems import BUSY, INPUT_ERRORS
from mapio import NATURAL_PATTERN, InvalidValueError, list_pattern, parse_int

router = APIRouter(tags=["plans"], responses={**INPUT_ERRORS, **BUSY})

LeafFormat = Literal["objects", "columns"]
REGION_PATTERN = list_pattern(NATURAL_PATTERN, 4)


def _region(text: str | None) -> tuple[int, int, int, int] | None:
    """``top,left,bottom,right`` (cells, inclusive) through mapio's integer parser."""
    if text is None:
        return None
    try:
        top, left, bottom, right = (parse_int(part, "region") for part in text.split(","))
    except InvalidValueError as exc:
        raise InputError.at(exc.field, exc.reason, "query") from None
    if top > bottom or left > right:
        raise InputError.at(
            "region",
            f"region {top},{left},{bottom},{right} is empty: top <= bottom and left <= right",
            "query",
        )
    return top, left, bottom, right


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
async def abstraction(
    record: MapRecordDep,
    params: CostQueryDep,
    planning: PlanningDep,
    settings: SettingsDep,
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
    region: Annotated[
        str | None,
        Query(
            pattern=REGION_PATTERN,
            max_length=100,
            description="Only the leaves that overlap these cells: `top,left,bottom,right` "
            "(inclusive); `vertices` still counts the whole tree.",
            examples=["0,0,127,127"],
        ),
    ] = None,
) -> Response:
    """The leaves of T_beta with their block costs and epsilon-obstacle flags, for drawing.

    A tree with more leaves than `QTREE_MAX_ABSTRACTION_LEAVES` (in the region
    asked for) is refused with 422: ask for a smaller beta or a region.
    """
    require_grid(record.geometry, "the abstraction route")
    await planning.ensure_prepared(record)
    job = AbstractionJob(
        map=record.at,
        beta=beta,
        params=params,
        max_leaves=settings.max_abstraction_leaves,
        region=_region(region),
        columns=leaf_format == "columns",
    )
    return Response(await planning.answer(job, "query"), media_type="application/json")
