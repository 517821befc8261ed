"""Hostile inputs against a running service: status, time, memory, and /healthz meanwhile.

Run from the repository root::

    python bench/hostile_inputs.py [--source DIR] [--label NAME]

``--source`` is the repository root the server is started from (default: this
checkout), so the same inputs can be sent to an older revision checked out
beside it (``git worktree add /tmp/old <rev>``) and the two printouts compared.

For each input, in a fresh server (``python -m uvicorn --factory
app.web.app:create_app`` on a free
loopback port, default settings, a temporary data directory): the request is
sent with httpx while one thread samples the service's resident memory
(``VmRSS`` of ``/proc/<pid>/status``, its planner processes included, every
5 ms) and a process of its own polls ``GET /healthz`` every 10 ms (one request
in flight; :mod:`health`). Printed: the status, the request's wall time, the
peak resident memory and its growth over the level before the request, and the
slowest ``/healthz`` answer during it. A fresh server per input keeps one
input's memory out of the next.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
from health import health_pollers
from maps import Report, describe_machine, synthetic_grid
from service_load import free_port

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
MIB = 1024 * 1024
HEALTH_INTERVAL_S = 0.01

BILLION_LAUGHS = (ROOT / "tests" / "data" / "billion_laughs.yaml").read_bytes()
ROS_YAML = (
    "image: map.pgm\nresolution: {res}\norigin: [{ox}, 0.0, 0.0]\nnegate: 0\n"
    "occupied_thresh: 0.65\nfree_thresh: 0.25\n"
)
PGM = b"P5\n8 8\n255\n" + bytes([254]) * 64


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def truncated_png() -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + body))
        return struct.pack(">I", len(body)) + kind + body + crc

    rows = b"".join(b"\x00" + bytes([200]) * 64 for _ in range(10))
    ihdr = struct.pack(">IIBBBBB", 64, 64, 8, 0, 0, 0, 0)
    signature = b"\x89PNG\r\n\x1a\n"
    return (
        signature + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")
    )


@dataclass
class Outcome:
    status: str
    seconds: float
    peak_mib: float
    growth_mib: float
    healthz_max_ms: float


class Server:
    """One service process from ``source``, with its memory sampled."""

    def __init__(self, source: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data = tempfile.TemporaryDirectory(prefix="qtree-hostile-")
        env = {**os.environ, "PYTHONPATH": str(source), "QTREE_DATA_DIR": self.data.name}
        self.log = open(os.devnull, "w")  # noqa: SIM115 (closed in stop)
        self.process = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "app.web.app:create_app",
             "--host", "127.0.0.1", "--port", str(self.port), "--no-access-log"],
            cwd=source, env=env, stdout=self.log, stderr=self.log,
        )  # fmt: skip
        deadline = time.monotonic() + 300
        with httpx.Client(base_url=self.url, timeout=2) as client:
            while time.monotonic() < deadline:
                try:
                    if client.get("/maps/demo").status_code == 200:
                        ready = client.get("/readyz").status_code
                        if ready in (200, 404):  # 404: a revision without /readyz
                            return
                except httpx.TransportError:
                    pass
                time.sleep(0.2)
        raise RuntimeError("the server did not start")

    def rss_mib(self) -> float:
        """Resident memory of the service: its process and its planner processes, if any."""
        pid = self.process.pid
        pids = [pid] + [
            int(child) for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        ]
        total = 0
        for each in pids:
            with contextlib.suppress(OSError):
                status = Path(f"/proc/{each}/status").read_text()
                line = next(line for line in status.splitlines() if line.startswith("VmRSS:"))
                total += int(line.split()[1])
        return total / 1024

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
        self.log.close()
        self.data.cleanup()


def measure(server: Server, send: Callable[[httpx.Client], str]) -> Outcome:
    """Run ``send`` (which returns a status text) while sampling memory and /healthz."""
    stop = threading.Event()
    peak = [server.rss_mib()]
    before = peak[0]

    def sample_memory() -> None:
        while not stop.is_set():
            peak[0] = max(peak[0], server.rss_mib())
            time.sleep(0.005)

    sampler = threading.Thread(target=sample_memory)
    sampler.start()
    with health_pollers([server.url], HEALTH_INTERVAL_S) as health:
        began = time.perf_counter()
        try:
            with httpx.Client(base_url=server.url, timeout=600) as client:
                status = send(client)
        except httpx.HTTPError as exc:
            status = f"{type(exc).__name__}"
        seconds = time.perf_counter() - began
    stop.set()
    sampler.join()
    if health.failures:
        status += f" (healthz failed {health.failures.total()}x)"
    return Outcome(
        status, seconds, peak[0], peak[0] - before, 1000 * max(health.latencies_s, default=0.0)
    )


def upload(data: bytes, yaml_text: bytes | None = None) -> Callable[[httpx.Client], str]:
    def send(client: httpx.Client) -> str:
        files = {"file": ("m", data)}
        if yaml_text is not None:
            files["yaml"] = ("m.yaml", yaml_text)
        response = client.post("/maps", files=files)
        return f"{response.status_code} ({len(response.content)} B)"

    return send


def metres_plan(yaml_text: bytes) -> Callable[[httpx.Client], str]:
    def send(client: httpx.Client) -> str:
        response = client.post("/maps", files={"file": ("m", PGM), "yaml": ("m.yaml", yaml_text)})
        if response.status_code != 201:
            return f"upload {response.status_code}"
        body = {"start": {"x": 1e307, "y": 0.1}, "goal": {"x": 1e307, "y": 0.2}}
        plan = client.post(f"/maps/{response.json()['id']}/plan", json=body)
        return f"upload 201, plan {plan.status_code}"

    return send


def request(method: str, path: str, **kwargs) -> Callable[[httpx.Client], str]:
    def send(client: httpx.Client) -> str:
        response = client.request(method, path, **kwargs)
        allow = f" Allow: {response.headers['allow']}" if "allow" in response.headers else ""
        return f"{response.status_code}{allow}"

    return send


def on_big_map(then: Callable[[httpx.Client, str], str]) -> Callable[[Server], Outcome]:
    """Upload a 2048^2 map first (untimed), then measure ``then`` on it."""

    def run(server: Server) -> Outcome:
        grid = synthetic_grid(2048, seed=0).astype(np.float32)
        with httpx.Client(base_url=server.url, timeout=600) as client:
            map_id = client.post("/maps", files={"file": ("big.npy", npy(grid))}).json()["id"]
        return measure(server, lambda client: then(client, map_id))

    return run


def abstraction_without_beta(client: httpx.Client, map_id: str) -> str:
    response = client.get(f"/maps/{map_id}/abstraction")
    return f"{response.status_code} ({len(response.content) / MIB:.0f} MiB)"


def concurrent_plans(client: httpx.Client, map_id: str) -> str:
    results: list[int] = []

    def one(i: int) -> None:
        with httpx.Client(base_url=client.base_url, timeout=600) as c:
            body = {"start": [10 + i, 10], "goal": [2000, 2030 - i]}
            results.append(c.post(f"/maps/{map_id}/plan", json=body).status_code)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(16)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    counts = {code: results.count(code) for code in sorted(set(results))}
    return " ".join(f"{n}x{code}" for code, n in counts.items())


@functools.cache
def over_limit_json() -> bytes:
    """A 7680 x 4096 JSON grid (60 MiB), made once, outside the timed request: building it
    takes a core the service would otherwise have."""
    row = ",".join(["0"] * 4096)
    return ('{"occupancy": [' + ",".join(f"[{row}]" for _ in range(7680)) + "]}").encode()


def json_over_limit(client: httpx.Client) -> str:
    body = over_limit_json()
    response = client.post("/maps", content=body, headers={"content-type": "application/json"})
    return f"{response.status_code} ({len(body) / MIB:.0f} MiB body)"


INPUTS: list[tuple[str, Callable[[Server], Outcome]]] = [
    ("1 x 8192 .npy strip", lambda s: measure(s, upload(npy(np.zeros((1, 8192)))))),
    ("billion-laughs map YAML (438 B)", lambda s: measure(s, upload(PGM, BILLION_LAUGHS))),
    ("abstraction without beta, 2048^2", on_big_map(abstraction_without_beta)),
    ("16 concurrent plans, 2048^2", on_big_map(concurrent_plans)),
    ("JSON grid over the cell limit (60 MiB)", lambda s: measure(s, json_over_limit)),
    (
        "Moving AI height of 5000 digits",
        lambda s: measure(s, upload(b"type octile\nheight " + b"9" * 5000 + b"\nwidth 2\nmap\n")),
    ),
    (
        "PGM width of 5000 digits",
        lambda s: measure(s, upload(b"P5\n" + b"9" * 5000 + b" 2\n255\n\x00\x00")),
    ),
    (
        "OccupancyGrid info.width of 5000 digits",
        lambda s: measure(s, upload(b'{"info": {"width": ' + b"9" * 5000 + b', "height": 1}}')),
    ),
    (
        "YAML negate of 5000 digits",
        lambda s: measure(
            s,
            upload(
                PGM,
                ROS_YAML.format(res=0.05, ox=0.0)
                .replace("negate: 0", "negate: " + "9" * 5000)
                .encode(),
            ),
        ),
    ),
    (
        "stream start= of 5000 digits",
        lambda s: measure(
            s, request("GET", "/maps/demo/plan/stream?start=" + "9" * 5000 + ",1&goal=1,1")
        ),
    ),
    (
        "subnormal resolution, then a plan in metres",
        lambda s: measure(s, metres_plan(ROS_YAML.format(res="5e-324", ox=0.0).encode())),
    ),
    (
        "origin 1e308, then a plan in metres",
        lambda s: measure(s, metres_plan(ROS_YAML.format(res=0.05, ox="1e308").encode())),
    ),
    (
        "abstraction?beta=inf",
        lambda s: measure(s, request("GET", "/maps/demo/abstraction?beta=inf")),
    ),
    ("PNG whose IDAT stops after 10 of 64 rows", lambda s: measure(s, upload(truncated_png()))),
    (
        "non-UTF-8 JSON body on /plan",
        lambda s: measure(
            s,
            request(
                "POST",
                "/maps/demo/plan",
                content=b'{"start": [1, 1], "goal": "\xff"}',
                headers={"content-type": "application/json"},
            ),
        ),
    ),
    (
        '"lambda2": false',
        lambda s: measure(
            s,
            request(
                "POST", "/maps/demo/plan", json={"start": [4, 4], "goal": [5, 5], "lambda2": False}
            ),
        ),
    ),
    (
        '"beta": Infinity',
        lambda s: measure(
            s,
            request(
                "POST",
                "/maps/demo/plan",
                content=b'{"start": [4, 4], "goal": [5, 5], "beta": Infinity}',
                headers={"content-type": "application/json"},
            ),
        ),
    ),
    ("OPTIONS /maps", lambda s: measure(s, request("OPTIONS", "/maps"))),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--source", type=Path, default=ROOT, help="repository root to serve")
    parser.add_argument("--label", default=None, help="name of the run in the printout")
    args = parser.parse_args()
    source = args.source.resolve()
    report = Report()
    for line in describe_machine():
        report(line)
    report(f"server from {source} ({args.label or 'this checkout'})")
    report()
    header = (
        f"{'input':45} {'status':28} {'time s':>8} {'peak MiB':>9} {'+MiB':>7} {'hz max ms':>10}"
    )
    report(header)
    report("-" * len(header))
    over_limit_json()  # built before any timing
    for name, run in INPUTS:
        server = Server(source)
        try:
            outcome = run(server)
        finally:
            server.stop()
        report(
            f"{name:45} {outcome.status[:28]:28} {outcome.seconds:8.3f} {outcome.peak_mib:9.0f} "
            f"{outcome.growth_mib:7.0f} {outcome.healthz_max_ms:10.1f}"
        )
    RESULTS.mkdir(exist_ok=True)
    report.save(RESULTS / f"hostile_inputs{'_' + args.label if args.label else ''}.txt")


if __name__ == "__main__":
    main()
