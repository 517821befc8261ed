"""One-shot plans: the optimal path on one tree T_beta, or on T_W."""

from __future__ import annotations

from fastapi import APIRouter

from app.deps import EntryDep, PathShapeDep, StreamsDep
from app.inputs import cost_parameters, planning_problem
from app.problems import BODY_ERRORS, BUSY, INPUT_ERRORS, planner_inputs
from app.schemas import NavPathPlan, Plan, PlanRequest
from planner_core import plan

router = APIRouter(tags=["plans"], responses={**INPUT_ERRORS, **BODY_ERRORS, **BUSY})


@router.post("/maps/{map_id}/plan", response_model=Plan | NavPathPlan)
def plan_once(body: PlanRequest, entry: EntryDep, streams: StreamsDep, shape: PathShapeDep) -> Plan:
    """The optimal path on T_beta, or on the finest tree T_W when beta is null or absent.

    On T_W the path is the optimal finest-resolution path (`optimal: true`). A
    plan takes one of the planning slots streams take too.
    """
    params = cost_parameters(body.epsilon, body.lambda1, body.lambda2, "body")
    problem = planning_problem(entry, body.start, body.goal, params, "body")
    lease = streams.acquire()
    try:
        with planner_inputs("body"):
            refinement = plan(entry.pmap, problem, beta=body.beta, costs=entry.costs(params))
    finally:
        lease.release()
    return shape.apply(Plan.from_refinement(refinement, entry.frame))
