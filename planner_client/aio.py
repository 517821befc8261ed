"""The asyncio client: :class:`AsyncClient`, the methods of :class:`~planner_client.Client`
as coroutines and an async stream."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from types import TracebackType
from typing import Any

import httpx
from httpx_sse import aconnect_sse

from planner_client._protocol import (
    MapFile,
    PathFormat,
    StreamResume,
    YamlFile,
    checked,
    ended_early,
    map_path,
    patch_request,
    problem_body,
    retry_after,
    shape_query,
    upload_parts,
)
from planner_client.client import DEFAULT_TIMEOUT_S
from planner_client.errors import ApiError
from planner_client.models import (
    Done,
    MapChanged,
    MapInfo,
    MapPatched,
    Plan,
    Point,
    Refinement,
    Settled,
)

__all__ = ["AsyncClient"]


class AsyncClient:
    """An asyncio client of the qtree-planner service; see :class:`~planner_client.Client`,
    whose methods these are, awaited (and ``stream`` iterated with ``async for``).

    Examples
    --------
    >>> async def refinements_and_done():
    ...     async with AsyncClient(base_url) as client:
    ...         info = await client.get_map("demo")
    ...         events = [event async for event in client.stream("demo", (4, 4), (123, 123))]
    ...     return info, events
    >>> info, (*refinements, done) = asyncio.run(refinements_and_done())
    >>> info.height, done.reason, refinements[-1].optimal
    (128, 'optimal', True)
    """

    def __init__(self, base_url: str, *, timeout: float = DEFAULT_TIMEOUT_S) -> None:
        self._http = httpx.AsyncClient(base_url=base_url, timeout=timeout)

    async def close(self) -> None:
        """Close the connections."""
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.close()

    async def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        retries = 0
        while True:
            response = await self._http.request(method, path, **kwargs)
            delay = retry_after(response, retries)
            if delay is None:
                return checked(response)
            retries += 1
            await asyncio.sleep(delay)

    async def upload_map(
        self,
        file: MapFile,
        yaml: YamlFile | None = None,
        name: str | None = None,
        unknown: float | None = None,
    ) -> MapInfo:
        """Store a map (see :meth:`Client.upload_map <planner_client.Client.upload_map>`)."""
        files, fields = upload_parts(file, yaml, name, unknown)
        response = await self._request("POST", "/maps", files=files, data=fields)
        return MapInfo.from_json(response.json())

    async def maps(self) -> list[MapInfo]:
        """Every stored map, oldest first."""
        response = await self._request("GET", "/maps")
        return [MapInfo.from_json(m) for m in response.json()["maps"]]

    async def get_map(self, map_id: str) -> MapInfo:
        """One stored map (:class:`ApiError` 404 when there is none with this id)."""
        return MapInfo.from_json((await self._request("GET", map_path(map_id))).json())

    async def delete_map(self, map_id: str) -> None:
        """Forget a map (:class:`ApiError` 404 when there is none with this id)."""
        await self._request("DELETE", map_path(map_id))

    async def patch_map(
        self,
        map_id: str,
        top: int,
        left: int,
        values: Any,
        *,
        if_version: int | None = None,
    ) -> MapPatched:
        """Give a rectangle of a map new values (see :meth:`Client.patch_map
        <planner_client.Client.patch_map>`)."""
        request = patch_request(top, left, values, if_version)
        response = await self._request("PATCH", map_path(map_id), **request)
        return MapPatched.from_json(response.json())

    async def plan(
        self,
        map_id: str,
        start: Point,
        goal: Point,
        beta: float | None = None,
        *,
        epsilon: float | None = None,
        lambda1: float | None = None,
        lambda2: float | None = None,
        format: PathFormat = "plan",
        waypoints: bool = False,
    ) -> Plan:
        """One plan (see :meth:`Client.plan <planner_client.Client.plan>`)."""
        body = problem_body(
            start, goal, beta=beta, epsilon=epsilon, lambda1=lambda1, lambda2=lambda2
        )
        query = shape_query(format, waypoints)
        response = await self._request("POST", map_path(map_id, "plan"), json=body, params=query)
        return Plan.from_json(response.json())

    async def stream(
        self,
        map_id: str,
        start: Point,
        goal: Point,
        deadline: float | None = None,
        *,
        epsilon: float | None = None,
        lambda1: float | None = None,
        lambda2: float | None = None,
        format: PathFormat = "plan",
        waypoints: bool = False,
        follow: bool = False,
    ) -> AsyncIterator[Refinement | MapChanged | Settled | Done]:
        """The plan stream, resumed when dropped (see
        :meth:`Client.stream <planner_client.Client.stream>`).

        To leave the loop early and close the connection at once, iterate
        inside ``contextlib.aclosing(client.stream(...))``.
        """
        body = problem_body(start, goal, epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)
        if follow:
            body["follow"] = True
        resume = StreamResume(body, shape_query(format, waypoints), deadline)
        url = map_path(map_id, "plan", "stream")
        while True:
            if resume.reconnecting:
                unready = await self._unready()
                if unready is not None:
                    await asyncio.sleep(resume.failed(unready))
                    continue
            try:
                async with aconnect_sse(self._http, "POST", url, **resume.request()) as source:
                    response = source.response
                    wait = resume.busy(response)
                    if wait is None:
                        if response.is_error:
                            await response.aread()
                            raise ApiError.from_response(response)
                        async for sse in source.aiter_sse():
                            event = resume.accept(sse, response.status_code)
                            if event is not None:
                                yield event
                            if isinstance(event, Done):
                                return
                        wait = resume.failed(ended_early())
            except httpx.TransportError as error:
                wait = resume.failed(error)
            await asyncio.sleep(wait)

    async def _unready(self) -> Exception | None:
        """None when the service answers ``/readyz`` with 200; else why not."""
        try:
            response = await self._http.get("/readyz")
        except httpx.TransportError as error:
            return error
        return None if response.status_code == 200 else ApiError.from_response(response)
