"""A patched map's latest version written whole once its patches go quiet (issue 22).

Patches write each planner process's own copy-on-write pages of a map. Once
the patches stop, one process writes the latest version into the prepared
files and every process maps it from there: their own pages of the map go
back (counted in ``/proc/<pid>/smaps``), and a service started later on the
same data directory plans on that version without replaying its patches.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest
from live import live_server
from reference import reference_cell_costs, reference_finest_cost

SIDE = 96
START, GOAL = (2, 2), (93, 93)
PATCHES = 6
LAST_PATCH = {"top": 20, "left": 30, "values": [[1.0]]}

pytestmark = pytest.mark.slow  # starts services of its own, two in a row


def _own_prepared_bytes(pid: int, root: Path) -> int:
    """Bytes of a process's own (written, private) pages in its mappings of prepared files."""
    own, in_root = 0, False
    for line in Path(f"/proc/{pid}/smaps").read_text().splitlines():
        fields = line.split()
        if "-" in fields[0] and len(fields) >= 5:  # a mapping's header line
            in_root = len(fields) == 6 and fields[5].startswith(str(root))
        elif in_root and fields[0] == "Private_Dirty:":
            own += int(fields[1]) * 1024
    return own


def _patch(index: int) -> dict:
    """A wall across the middle with a gap that moves: each version has another optimum."""
    values = np.ones((4, SIDE - 8))
    values[:, 8 * index : 8 * index + 6] = 0.0
    return {"top": 40 + 8 * (index % 2), "left": 4, "values": values.tolist()}


def _optimum(grid: np.ndarray) -> float:
    costs, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return reference_finest_cost(costs, START, GOAL)


def _plan(client: httpx.Client, map_id: str) -> dict:
    body = {"start": list(START), "goal": list(GOAL)}
    response = client.post(f"/maps/{map_id}/plan", json=body)
    assert response.status_code == 200, response.text
    return response.json()


def test_quiet_patches_are_written_whole_and_the_processes_share_them_again(
    tmp_path: Path,
) -> None:
    grid = np.random.default_rng(5).uniform(0.0, 0.3, (SIDE, SIDE))
    settings = {
        "QTREE_DATA_DIR": str(tmp_path),
        "QTREE_WORKERS": "2",
        "QTREE_LOG_LEVEL": "debug",
        "QTREE_WRITE_VERSIONS_AFTER_SECONDS": "0.5",
    }
    with live_server(**settings) as server, httpx.Client(base_url=server.url) as client:
        uploaded = client.post("/maps", json={"occupancy": grid.tolist()})
        assert uploaded.status_code == 201, uploaded.text
        map_id = uploaded.json()["id"]
        for index in range(PATCHES):
            body = _patch(index)
            response = client.patch(f"/maps/{map_id}", json=body)
            assert response.status_code == 200, response.text
            rows = np.asarray(body["values"])
            grid[body["top"] : body["top"] + rows.shape[0], 4 : 4 + rows.shape[1]] = rows
            assert _plan(client, map_id)["map_version"] == index + 2
        version = PATCHES + 1
        # Every process applied the patches on its own pages of the map.
        server.wait_log(lambda e: e["msg"] == "patch applied" and e["version"] == version)
        root = tmp_path / "prepared"
        pids = server.worker_pids()
        assert len(pids) == 2

        written = server.wait_log(lambda e: e["msg"] == "version written")
        assert written["map"] == map_id and written["version"] == version
        # (The warm-up maps a version of its own demo map too.)
        first = server.wait_log(lambda e: e["msg"] == "version mapped" and e["map"] == map_id)
        second = server.wait_log(
            lambda e: e["msg"] == "version mapped" and e["map"] == map_id and e is not first,
            server.logs.index(first),
        )
        assert {(e["map"], e["version"]) for e in (first, second)} == {(map_id, version)}
        assert [_own_prepared_bytes(pid, root) for pid in pids] == [0, 0]
        plan = _plan(client, map_id)
        assert plan["map_version"] == version
        assert np.isclose(plan["cost"], _optimum(grid), rtol=1e-9)
        # A patch after it writes the processes' own pages again. One cell is too few for
        # the version to be written.
        response = client.patch(f"/maps/{map_id}", json=LAST_PATCH)
        assert response.status_code == 200
        server.wait_log(lambda e: e["msg"] == "patch applied" and e["version"] == version + 1)
        assert any(_own_prepared_bytes(pid, root) > 0 for pid in pids)

    # A service started later on the data directory starts at the written version: of the
    # patches, it applies the last one only, and plans to the optimum.
    grid[LAST_PATCH["top"], LAST_PATCH["left"]] = LAST_PATCH["values"][0][0]
    with live_server(**settings) as server, httpx.Client(base_url=server.url) as client:
        plan = _plan(client, map_id)
        assert plan["map_version"] == version + 1
        assert np.isclose(plan["cost"], _optimum(grid), rtol=1e-9)
        applied = [
            e["version"] for e in server.logs if e["msg"] == "patch applied" and e["map"] == map_id
        ]
        assert applied == [version + 1]
