"""Liveness: does the process answer."""

from fastapi import APIRouter

from app.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """Liveness probe: answers 200 while the process serves requests (on the event loop)."""
    return Health(status="ok")
