"""Liveness (does the process answer) and readiness (is it warm and loaded)."""

from fastapi import APIRouter, Request, Response

from app.schemas import Health, Ready
from app.web.problems import problem_doc, problem_response

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """Liveness probe: answers 200 while the process serves requests (on the event loop)."""
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Ready,
    responses={503: problem_doc("Not ready: the detail says what it waits for.")},
)
async def readyz(request: Request) -> Ready | Response:
    """Readiness probe: 200 once the demo map is loaded and the planner's kernels are compiled,
    while the map store answers (a Redis store is checked every second).

    Otherwise 503, and the problem's `detail` names what the service waits for.
    """
    waiting = request.app.state.readiness.waiting_for
    if waiting:
        return problem_response(
            503, "not ready: waiting for " + " and ".join(waiting), headers={"Retry-After": "1"}
        )
    return Ready(status="ready")
