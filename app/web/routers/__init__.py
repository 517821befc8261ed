"""The service's routes, one router per resource: health, maps, plans, streams, abstraction,
viewer."""

from app.web.routers import abstraction, health, maps, plans, streams, viewer

ROUTERS = (
    health.router,
    maps.router,
    plans.router,
    streams.router,
    abstraction.router,
    viewer.router,
)
"""Every router of the service, in the order the OpenAPI document lists them."""

__all__ = ["ROUTERS"]
