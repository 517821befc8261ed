"""What the blocking and the asyncio client share: request bodies, retries, stream resumption.

Both clients do their I/O themselves and ask this module what to send, how
long to wait and what an answer means, so the two behave the same.
"""

from __future__ import annotations

import email.utils
import io
import operator
import os
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal
from urllib.parse import quote

import httpx
import numpy as np
from httpx_sse import ServerSentEvent

from planner_client.errors import ApiError
from planner_client.models import XY, Done, MapChanged, Point, Refinement, Settled

PathFormat = Literal["plan", "nav_path"]
MapFile = str | os.PathLike[str] | bytes | np.ndarray
"""A map to upload: a file's path, its bytes, or a grid of p(occupied) as a numpy array."""
YamlFile = str | os.PathLike[str] | bytes

BUSY_RETRIES = 5
"""Times a request answered 503 with ``Retry-After`` is sent again before it fails."""
MAX_RETRY_AFTER_S = 30.0
"""The longest wait a ``Retry-After`` may ask for; longer ones are cut to it."""
RECONNECTS = 8
"""Attempts to get a dropped stream going again before it fails; reset by every refinement."""
RECONNECT_DELAY_S = 0.25
"""The wait before the first reconnection attempt; it doubles with each failed attempt."""
MAX_RECONNECT_DELAY_S = 4.0
"""The longest wait between reconnection attempts: eight attempts span about 20 s, a
service restart on a warm compiler cache."""
SHUTDOWN = "shutdown"
"""The ``done`` reason of a stream its service ended because it is stopping."""
MIN_DEADLINE_S = 0.001
"""The deadline a stream sends again once the caller's deadline has passed: the service
then ends it with ``done`` (reason ``deadline``) at once."""


def map_path(map_id: str, *rest: str) -> str:
    """The URL path of a map or of one of its routes."""
    return "/".join(["/maps", quote(map_id, safe=""), *rest])


def point_json(point: Point, name: str) -> list[int] | dict[str, float]:
    """A start or goal as the API's JSON: ``[row, col]`` or a voxel's ``[x, y, z]``, or
    ``{"x": .., "y": ..}`` (with ``"z"`` when the point has one).

    Raises
    ------
    TypeError
        If a cell's or a voxel's numbers are not integers, or the point is none of the forms.
    """
    if isinstance(point, XY):
        return _metres(point.x, point.y, point.z)
    if isinstance(point, Mapping):
        return _metres(point["x"], point["y"], point.get("z"))
    try:
        numbers = [operator.index(number) for number in point]
    except TypeError:
        numbers = []
    if len(numbers) not in (2, 3):
        raise TypeError(
            f"{name} must be (row, col) with integers, or (x, y, z) on a voxel map, "
            f'XY(x, y[, z]) or {{"x": .., "y": ..[, "z": ..]}}, got {point!r}'
        )
    return numbers


def _metres(x: float, y: float, z: float | None) -> dict[str, float]:
    metres = {"x": float(x), "y": float(y)}
    return metres if z is None else {**metres, "z": float(z)}


def problem_body(start: Point, goal: Point, **values: float | None) -> dict[str, Any]:
    """A plan or stream body: start, goal, and the values given (None: the service's default)."""
    body: dict[str, Any] = {"start": point_json(start, "start"), "goal": point_json(goal, "goal")}
    body.update({key: value for key, value in values.items() if value is not None})
    return body


def patch_request(top: int, left: int, values: Any, if_version: int | None) -> dict[str, Any]:
    """The keyword arguments of a ``PATCH /maps/{id}`` request: probability rows from
    ``(top, left)`` (NaN as null: kept), conditional on the map's version when
    ``if_version`` is given."""
    rows = np.asarray(values, dtype=np.float64)
    if rows.ndim != 2:
        raise ValueError(f"values must be a 2-D array of p(occupied), got shape {rows.shape}")
    kept = np.isnan(rows)  # sent as null: the cell stays as it is
    json_rows = np.where(kept, None, rows).tolist() if kept.any() else rows.tolist()
    request: dict[str, Any] = {"json": {"top": top, "left": left, "values": json_rows}}
    if if_version is not None:
        request["headers"] = {"If-Match": f'"{if_version}"'}
    return request


def shape_query(path_format: PathFormat, waypoints: bool) -> dict[str, str]:
    """The query that asks for paths in a format, as waypoints or not (defaults omitted)."""
    query = {}
    if path_format != "plan":
        query["format"] = path_format
    if waypoints:
        query["waypoints"] = "true"
    return query


def _file_part(file: MapFile | YamlFile, default_name: str) -> tuple[str, bytes]:
    if isinstance(file, np.ndarray):
        buffer = io.BytesIO()
        np.save(buffer, file, allow_pickle=False)
        return default_name, buffer.getvalue()
    if isinstance(file, bytes | bytearray | memoryview):
        return default_name, bytes(file)
    path = Path(file)
    return path.name, path.read_bytes()


def upload_parts(
    file: MapFile, yaml: YamlFile | None, name: str | None, unknown: float | None
) -> tuple[dict[str, tuple[str, bytes]], dict[str, str]]:
    """The multipart files and fields of ``POST /maps``.

    A path is read; an array goes as a ``.npy`` file. The service names the
    map after the file part when no name is given (``map.npy`` for an array,
    ``map`` for bytes).
    """
    is_array = isinstance(file, np.ndarray)
    files = {"file": _file_part(file, "map.npy" if is_array else "map")}
    if yaml is not None:
        files["yaml"] = _file_part(yaml, "map.yaml")
    fields = {}
    if name is not None:
        fields["name"] = name
    if unknown is not None:
        fields["unknown"] = repr(float(unknown))
    return files, fields


def checked(response: httpx.Response) -> httpx.Response:
    """The response, read, when its status is not an error; else :class:`ApiError`."""
    if response.is_error:
        raise ApiError.from_response(response)
    return response


def retry_after(response: httpx.Response, retries_done: int) -> float | None:
    """Seconds to wait before sending a request again: for a 503 with ``Retry-After`` while
    retries are left (:data:`BUSY_RETRIES`); None when the answer stands."""
    if response.status_code != 503 or retries_done >= BUSY_RETRIES:
        return None
    value = response.headers.get("Retry-After", "").strip()
    if value.isdigit():
        seconds = float(value)
    else:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        seconds = (when - datetime.now(UTC)).total_seconds()
    return min(max(seconds, 0.0), MAX_RETRY_AFTER_S)


class StreamResume:
    """The state of one plan stream across its connections.

    It keeps the last refinement received (its map version and its seq), so a
    new connection sends ``Last-Event-ID`` and the service resumes after it;
    it drops any refinement already received and refuses a gap, or a version
    that changes without an ``event: map``; it counts failed attempts and
    says how long to wait before the next.

    Parameters
    ----------
    body : dict
        The ``POST .../plan/stream`` body, without the deadline.
    query : dict
        The query of the stream (the paths' shape).
    deadline : float or None
        Seconds from now: the first request sends it as it is, later ones the time left.
    """

    def __init__(self, body: dict[str, Any], query: dict[str, str], deadline: float | None) -> None:
        self.body = body
        self.query = query
        self.deadline = deadline
        self.deadline_at = None if deadline is None else time.monotonic() + deadline
        self.requests = 0
        self.version: int | None = None
        self.last_seq = 0
        self.seed: int | None = None
        """The version whose optimum the refinements on ``version`` began from, if they did
        (the first one's ``kept_from``): the service's event ids name it."""
        self.failures = 0
        self.busy_retries = 0

    @property
    def reconnecting(self) -> bool:
        """Whether the last attempt failed (the next one waits for the service to be ready)."""
        return self.failures > 0

    def request(self) -> dict[str, Any]:
        """The keyword arguments of the next connection's request."""
        body = dict(self.body)
        if self.deadline_at is not None:
            left = max(self.deadline_at - time.monotonic(), MIN_DEADLINE_S)
            body["deadline"] = left if self.requests else self.deadline
        self.requests += 1
        headers = {}
        if self.version is not None:
            seed = "" if self.seed is None else f"-{self.seed}"
            headers["Last-Event-ID"] = f"{self.version}-{self.last_seq}{seed}"
        return {"json": body, "params": self.query, "headers": headers}

    def accept(
        self, sse: ServerSentEvent, status: int
    ) -> Refinement | MapChanged | Settled | Done | None:
        """The event to hand on, or None for one to skip: a duplicate, an unknown event, a
        ``done`` with reason ``shutdown`` or an ``event: error`` with status 503 (its
        planner process died); the connection then closes and is resumed.

        Raises
        ------
        ApiError
            For any other ``event: error``, a refinement past the next one expected, or
            one on another version than the last without an ``event: map`` between.
        """
        if sse.event == "refinement":
            refinement = Refinement.from_json(sse.json())
            if self.version is None:
                self.version = refinement.map_version
            if refinement.map_version != self.version:
                raise ApiError(
                    status,
                    f"the stream went from map version {self.version} to "
                    f"{refinement.map_version} without an event: map",
                )
            if refinement.seq <= self.last_seq:
                return None
            if refinement.seq != self.last_seq + 1:
                raise ApiError(
                    status,
                    f"the stream went from refinement {self.last_seq} to {refinement.seq}",
                )
            self.last_seq = refinement.seq
            if refinement.kept_from is not None:
                self.seed = refinement.kept_from
            self.failures = 0
            return refinement
        if sse.event == "map":
            changed = MapChanged.from_json(sse.json())
            if changed.version == self.version:
                return None  # heard already, before a reconnection
            self.version, self.last_seq, self.seed = changed.version, 0, None
            return changed
        if sse.event == "settled":
            return Settled.from_json(sse.json())
        if sse.event == "done":
            done = Done.from_json(sse.json())
            # A service that is stopping ends its streams so: resume on the next one.
            return None if done.reason == SHUTDOWN else done
        if sse.event == "error":
            problem = sse.json()
            if problem.get("status") == 503:
                return None
            raise ApiError.from_problem(problem, 500)
        return None

    def failed(self, error: Exception) -> float:
        """Seconds to wait after a failed attempt; raises ``error`` when no attempt is left."""
        self.failures += 1
        if self.failures > RECONNECTS:
            raise error
        return min(RECONNECT_DELAY_S * 2.0 ** (self.failures - 1), MAX_RECONNECT_DELAY_S)

    def busy(self, response: httpx.Response) -> float | None:
        """Seconds to wait after a 503 with ``Retry-After``; None when the answer stands."""
        delay = retry_after(response, self.busy_retries)
        if delay is not None:
            self.busy_retries += 1
        return delay


def ended_early() -> httpx.RemoteProtocolError:
    """The error of a stream that closed before its ``done`` event."""
    return httpx.RemoteProtocolError("the plan stream closed before its done event")
