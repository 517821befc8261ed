"""One-shot plans: the optimal path on one tree T_beta, or on T_W."""

from __future__ import annotations

from fastapi import APIRouter, Response

from app.inputs import cost_parameters, planning_problem
from app.protocol import PlanJob
from app.schemas import NavPathPlan, Plan, PlanRequest
from app.web.deps import MapRecordDep, PathShapeDep, PlanningDep
from app.web.problems import BODY_ERRORS, BUSY, INPUT_ERRORS

router = APIRouter(tags=["plans"], responses={**INPUT_ERRORS, **BODY_ERRORS, **BUSY})


@router.post("/maps/{map_id}/plan", response_model=Plan | NavPathPlan)
async def plan_once(
    body: PlanRequest, record: MapRecordDep, planning: PlanningDep, shape: PathShapeDep
) -> Response:
    """The optimal path on T_beta, or on the finest tree T_W when beta is null or absent.

    On T_W the path is the optimal finest-resolution path (`optimal: true`). A
    plan takes one of the planning slots streams take too.
    """
    params = cost_parameters(body.epsilon, body.lambda1, body.lambda2, "body")
    problem = planning_problem(record.geometry, body.start, body.goal, params, "body")
    await planning.ensure_prepared(record)
    job = PlanJob(map=record.at, problem=problem, beta=body.beta, frame=record.frame, shape=shape)
    return Response(await planning.answer(job, "body"), media_type="application/json")
