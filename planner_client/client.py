"""The blocking client: :class:`Client`."""

from __future__ import annotations

import time
from collections.abc import Iterator
from types import TracebackType
from typing import Any

import httpx
from httpx_sse import connect_sse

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

__all__ = ["DEFAULT_TIMEOUT_S", "Client"]

DEFAULT_TIMEOUT_S = 60.0
"""Seconds any one connect, read or write may take. A stream sends a comment at least
every 15 s, so a stream silent for longer than this is taken for a dropped one."""


class Client:
    """A blocking client of the qtree-planner service.

    Every method sends one request (again, after the wait it asks for, when
    the service answers 503 with ``Retry-After``: at most
    :data:`~planner_client._protocol.BUSY_RETRIES` times) and returns the
    answer as dataclasses (:mod:`planner_client.models`). A problem the
    service answers raises :class:`~planner_client.ApiError`; a failure to
    reach it raises ``httpx.TransportError``.

    Parameters
    ----------
    base_url : str
        Where the service answers, e.g. ``"http://127.0.0.1:8000"``.
    timeout : float
        Seconds any one connect, read or write may take (:data:`DEFAULT_TIMEOUT_S`).

    Examples
    --------
    Upload a grid, plan on it, forget it (``base_url`` is the service's URL):

    >>> with Client(base_url) as client:
    ...     info = client.upload_map(np.zeros((16, 16)), name="empty")
    ...     plan = client.plan(info.id, (0, 0), (15, 15))
    ...     client.delete_map(info.id)
    >>> info.height, info.levels, plan.optimal, len(plan.path)
    (16, 4, True, 31)

    Plan across a 3-D voxel map, a Moving AI ``.3dmap`` (its size, then its blocked voxels),
    from voxel ``(x, y, z)`` to voxel, over the wall at x = 1:

    >>> with Client(base_url) as client:
    ...     info = client.upload_map(b"voxel 3 1 2\\n1 0 0\\n", name="wall.3dmap")
    ...     plan = client.plan(info.id, (0, 0, 0), (2, 0, 0))
    ...     client.delete_map(info.id)
    >>> info.depth, [tuple(block.voxel) for block in plan.path]
    (2, [(0, 0, 0), (0, 0, 1), (1, 0, 1), (2, 0, 1), (2, 0, 0)])

    Stream the demo map's refinements, each cheaper than the last, to the optimum:

    >>> with Client(base_url) as client:
    ...     *refinements, done = client.stream("demo", (4, 4), (123, 123))
    >>> done.reason, refinements[-1].optimal, done.refinements == refinements[-1].seq
    ('optimal', True, True)
    """

    def __init__(self, base_url: str, *, timeout: float = DEFAULT_TIMEOUT_S) -> None:
        self._http = httpx.Client(base_url=base_url, timeout=timeout)

    def close(self) -> None:
        """Close the connections."""
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        retries = 0
        while True:
            response = self._http.request(method, path, **kwargs)
            delay = retry_after(response, retries)
            if delay is None:
                return checked(response)
            retries += 1
            time.sleep(delay)

    def upload_map(
        self,
        file: MapFile,
        yaml: YamlFile | None = None,
        name: str | None = None,
        unknown: float | None = None,
    ) -> MapInfo:
        """Store a map: a map file (its path or its bytes) or a grid of p(occupied).

        Parameters
        ----------
        file : path, bytes or numpy.ndarray
            A map file in any format the service reads (PGM or PNG, with
            ``yaml`` for ROS map_server; OccupancyGrid JSON; Moving AI; .npy; the
            3-D voxel maps Moving AI ``.3dmap``, OctoMap ``.ot`` and ``.bt``), or a
            2-D array of p(occupied) in [0, 1] (sent as ``.npy``).
        yaml : path or bytes, optional
            The ROS map_server YAML of an image ``file``.
        name : str, optional
            A label; the service defaults it to the file's name.
        unknown : float, optional
            p(occupied) of the cells the file marks unknown (the service's default: 0.5).

        Returns
        -------
        MapInfo
        """
        files, fields = upload_parts(file, yaml, name, unknown)
        return MapInfo.from_json(self._request("POST", "/maps", files=files, data=fields).json())

    def maps(self) -> list[MapInfo]:
        """Every stored map, oldest first."""
        return [MapInfo.from_json(m) for m in self._request("GET", "/maps").json()["maps"]]

    def get_map(self, map_id: str) -> MapInfo:
        """One stored map (:class:`ApiError` 404 when there is none with this id)."""
        return MapInfo.from_json(self._request("GET", map_path(map_id)).json())

    def delete_map(self, map_id: str) -> None:
        """Forget a map (:class:`ApiError` 404 when there is none with this id)."""
        self._request("DELETE", map_path(map_id))

    def patch_map(
        self,
        map_id: str,
        top: int,
        left: int,
        values: Any,
        *,
        if_version: int | None = None,
    ) -> MapPatched:
        """Give a rectangle of a map new values: the map's next version.

        Parameters
        ----------
        map_id : str
        top, left : int
            The rectangle's first cell (row 0 is the top row).
        values : array_like, shape (rows, cols)
            p(occupied) in [0, 1] of its cells; NaN (or None) keeps a cell as it is.
        if_version : int, optional
            Patch only if the map is at this version (:class:`ApiError` 412 if it moved on).

        Returns
        -------
        MapPatched
        """
        request = patch_request(top, left, values, if_version)
        return MapPatched.from_json(self._request("PATCH", map_path(map_id), **request).json())

    def plan(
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
        """The optimal path on T_beta, or on the finest tree T_W when ``beta`` is None.

        Parameters
        ----------
        map_id : str
        start, goal : Point
            ``(row, col)``, or metres (``XY(x, y)``, ``{"x": .., "y": ..}``) on maps
            with a world frame. On a voxel map, a voxel ``(x, y, z)`` (a
            :class:`~planner_client.Voxel`), or metres with a z (``XY(x, y, z)``,
            ``{"x": .., "y": .., "z": ..}``) on one with a frame (an OctoMap).
        beta : float, optional
            The tree's beta; None plans on T_W (the optimum).
        epsilon, lambda1, lambda2 : float, optional
            Problem 1's parameters (None: the service's defaults).
        format : {"plan", "nav_path"}
            The path as blocks, or as a :class:`~planner_client.NavPath` (maps
            with a world frame only).
        waypoints : bool
            The path reduced to its ends and turns (the same path and cost).

        Returns
        -------
        Plan
            When no epsilon-feasible path exists, marked: ``infeasible`` says
            which end and why, and the path is the least-obstacle one.

        Raises
        ------
        ApiError
            422 naming the field at fault (a point off the map, or of two numbers
            on a voxel map, a parameter out of range, ``format`` on a map without a
            world frame), 404 for an unknown map, 503 once the retries are spent.
        """
        body = problem_body(
            start, goal, beta=beta, epsilon=epsilon, lambda1=lambda1, lambda2=lambda2
        )
        query = shape_query(format, waypoints)
        response = self._request("POST", map_path(map_id, "plan"), json=body, params=query)
        return Plan.from_json(response.json())

    def stream(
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
    ) -> Iterator[Refinement | MapChanged | Settled | Done]:
        """The plan stream: each :class:`~planner_client.Refinement`, then the
        :class:`~planner_client.Done` that says why it ended.

        When the map gets a new version (a patch) while the stream is open, a
        :class:`~planner_client.MapChanged` comes first, then the refinements
        on the new version (``map_version``), from ``seq`` 1: costs fall
        within a version, and may rise across one. With ``follow=True`` the
        stream stays open after each version's optimum: it yields a
        :class:`~planner_client.Settled` and waits for the next version,
        until the deadline (a Done) or until the caller leaves the loop.

        A dropped connection is opened again with ``Last-Event-ID``, after the
        service answers ``/readyz``, and the stream goes on after the last
        refinement received, without repeats or gaps (at most
        :data:`~planner_client._protocol.RECONNECTS` failed attempts in a
        row, then the last ``httpx.TransportError`` is raised). A 503 with
        ``Retry-After`` is waited out as in :meth:`plan`. Leaving the loop
        early closes the connection.

        Parameters
        ----------
        deadline : float, optional
            Seconds from this call after which the service ends the stream
            with the best path so far (``Done.reason == "deadline"``); a
            resumed stream asks for the time that is left.
        map_id, start, goal, epsilon, lambda1, lambda2, format, waypoints
            As in :meth:`plan`.
        follow : bool
            Stay open after the optimum and plan again on each new version of the map.

        Yields
        ------
        Refinement, MapChanged, Settled or Done
            The refinements, each no costlier than the last on its version, then one
            Done. A problem with no epsilon-feasible path gets one refinement, the
            least-obstacle path with ``infeasible`` set, and a Done with reason
            ``infeasible`` (with ``follow``: a Settled).
        """
        body = problem_body(start, goal, epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)
        if follow:
            body["follow"] = True
        resume = StreamResume(body, shape_query(format, waypoints), deadline)
        url = map_path(map_id, "plan", "stream")
        while True:
            if resume.reconnecting:
                unready = self._unready()
                if unready is not None:
                    time.sleep(resume.failed(unready))
                    continue
            try:
                with connect_sse(self._http, "POST", url, **resume.request()) as source:
                    response = source.response
                    wait = resume.busy(response)
                    if wait is None:
                        if response.is_error:
                            response.read()
                            raise ApiError.from_response(response)
                        for sse in source.iter_sse():
                            event = resume.accept(sse, response.status_code)
                            if event is not None:
                                yield event
                            if isinstance(event, Done):
                                return
                        wait = resume.failed(ended_early())
            except httpx.TransportError as error:
                wait = resume.failed(error)
            time.sleep(wait)

    def _unready(self) -> Exception | None:
        """None when the service answers ``/readyz`` with 200; else why not."""
        try:
            response = self._http.get("/readyz")
        except httpx.TransportError as error:
            return error
        return None if response.status_code == 200 else ApiError.from_response(response)
