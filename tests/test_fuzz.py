"""The OpenAPI document as a contract, fuzzed: schemathesis against a real service process.

Every operation gets a bounded number of generated requests (valid and
invalid ones); any 5xx, any status the document does not list, any response
whose body or content type breaks its schema fails the test.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from live import live_server
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

pytestmark = pytest.mark.slow

EXAMPLES_PER_OPERATION = 50
CHECKS = (
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
)


@pytest.fixture(scope="module")
def api() -> Iterator[tuple[str, schemathesis.BaseSchema]]:
    # Small maps and short streams keep the fuzzing fast; the limits are part of the contract.
    with live_server(
        QTREE_MAX_CELLS_PER_MAP="4096", QTREE_MAX_BODY_BYTES="1048576", QTREE_LOG_LEVEL="warning"
    ) as server:
        yield server.url, schemathesis.openapi.from_url(f"{server.url}/openapi.json")


def fuzzed(
    operation: schemathesis.APIOperation,
    mode: schemathesis.GenerationMode,
    base_url: str,
    calls: dict[str, int],
    client: httpx.Client,
):
    """A hypothesis test that sends ``operation`` cases generated in ``mode`` (valid or
    invalid inputs) and checks every answer."""

    @given(case=operation.as_strategy(generation_mode=mode), known_map=st.booleans())
    @settings(
        max_examples=EXAMPLES_PER_OPERATION,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    def keeps_contract(case: schemathesis.Case, known_map: bool) -> None:
        # Half the cases name a stored map, so planning code is reached, not only 404s.
        if known_map and "map_id" in (case.path_parameters or {}):
            case.path_parameters["map_id"] = (
                upload_tiny_map(client) if case.method.upper() == "DELETE" else "demo"
            )
        case.call_and_validate(base_url=base_url, checks=CHECKS, timeout=30)
        key = f"{operation.label} ({mode.value})"
        calls[key] = calls.get(key, 0) + 1

    return keeps_contract


def test_every_operation_keeps_its_contract(api: tuple[str, schemathesis.BaseSchema]) -> None:
    base_url, schema = api
    operations = [result.ok() for result in schema.get_all_operations()]
    # DELETE last, so the maps the other operations plan on stay.
    operations.sort(key=lambda operation: operation.method.upper() == "DELETE")
    calls: dict[str, int] = {}
    with httpx.Client(base_url=base_url) as client:
        for operation in operations:
            fuzzed(operation, schemathesis.GenerationMode.POSITIVE, base_url, calls, client)()
            # An operation whose inputs admit no invalid value has no negative cases.
            with contextlib.suppress(Unsatisfiable):
                fuzzed(operation, schemathesis.GenerationMode.NEGATIVE, base_url, calls, client)()
    print(calls)
    labels = {key.split(" (")[0] for key in calls}
    assert {"POST /maps", "GET /maps/{map_id}/plan/stream", "POST /maps/{map_id}/plan"} <= labels
    assert sum(calls.values()) >= 5 * len(calls)


def upload_tiny_map(client: httpx.Client) -> str:
    """A fresh map to delete: the demo map stays for the other cases."""
    response = client.post("/maps", json={"occupancy": [[0.0, 0.5], [0.25, 1.0]]})
    assert response.status_code == 201, response.text
    return response.json()["id"]
