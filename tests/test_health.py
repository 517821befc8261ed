"""The liveness endpoint, through the ASGI app in process."""

import asyncio

import httpx

from app.settings import Settings
from app.web.app import create_app

app = create_app(Settings(store_url="memory://"))


def get(path: str) -> httpx.Response:
    async def fetch() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
            return await client.get(path)

    return asyncio.run(fetch())


def test_healthz_answers_ok() -> None:
    response = get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok"}


def test_healthz_documented_with_example() -> None:
    response = get("/openapi.json")
    assert response.status_code == 200
    schema = response.json()
    assert schema["info"]["title"] == "qtree-planner"
    assert "/healthz" in schema["paths"]
    health = schema["components"]["schemas"]["Health"]
    assert health["properties"]["status"]["examples"] == ["ok"]
