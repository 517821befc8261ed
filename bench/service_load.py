"""Load test of the plan-stream service: N concurrent SSE clients against local servers.

Run from the repository root::

    .venv/bin/python bench/service_load.py [--clients 1 8 32 64] [--streams-per-client 3]
                                           [--size 512] [--workers W] [--replicas R]

What it does
------------
1. Starts the service itself, ``python -m app.cli serve --host 127.0.0.1
   --port P``, on a free loopback port (127.0.0.1 only), with
   ``QTREE_MAX_CONCURRENT_PLANS`` and ``QTREE_MAX_QUEUED_PLANS`` set to
   ``--cap`` (default: the largest client count), ``QTREE_WORKERS`` to
   ``--workers`` (default: the CPUs over the replicas) and a fresh data
   directory. With ``--replicas R`` > 1 it starts a redis-server (the tests'
   ``tests/redis_server.py``) and R services sharing it
   (``QTREE_STORE_URL``). Each server's log goes to a temporary file, whose
   tail is printed if something fails. It waits for ``GET /readyz``.
2. Uploads (``POST /maps``, a ``.npy`` file) the ``--size`` x ``--size`` synthetic
   probabilistic grid ``maps.synthetic_grid(size, seed)`` (recipe in
   ``bench/maps.py``) to the first replica.
3. Draws ``max(clients) * streams_per_client`` start/goal pairs with
   ``maps.random_pairs(occ, n, seed)``, plus one for a warm-up stream, which is
   run (untimed in the table) first on each replica, so the map is prepared
   there and numba's compiled code is loaded before anything is measured.
4. For each N in ``--clients``: N concurrent clients, each its own
   ``httpx.AsyncClient``, each streaming ``--streams-per-client`` plans one after
   the other with ``httpx_sse.aconnect_sse`` (``GET /maps/{id}/plan/stream``, no
   deadline, so every stream should end with the optimum and ``done``), client
   i on replica ``i % R``. Client i's stream j plans pair ``i *
   streams_per_client + j``, so a larger N plans the smaller N's pairs plus
   more. A 503 is counted and not retried. Meanwhile a separate task per
   replica polls ``GET /healthz`` every ``--health-interval`` (50 ms).

Measured per N (times are ``time.perf_counter`` on the client, from just before
the request is sent):

* first: until the first ``refinement`` event is received, p50 and p99;
* optimal: until the refinement with ``optimal: true`` is received, p50/p99;
* events/s: refinement events received by all clients over the N phase's wall
  time (from the first client's start to the last client's end);
* 503: streams refused by the stream cap (``Retry-After``), counted apart;
* errors: non-200 answers other than 503, ``event: error``, streams that ended
  without ``done`` or without an optimal refinement, timeouts and exceptions
  (the kinds are listed under the table);
* healthz: latency of the polled ``/healthz`` during the phase, p50/p99 and
  max, how many polls were made, how many took over 1 s (Kubernetes' default
  probe timeout) and how many failed (10 s timeout; the kinds are listed). The
  poller keeps one request in flight (a poll starts on the next 50 ms tick, or
  at once if the last one outlasted its tick), so it does not add to the load;
  but then a stalled server gets fewer polls, and p50 counts polls, not time:
  compare ``hz n`` with wall / 50 ms, and see ``hz max`` and ``hz >1s``;
* cpu: user + system CPU seconds during the phase of the server (its web
  process and planner processes, ``/proc/<pid>/stat``, Linux) and of this client process
  (``time.process_time``): with 2 cores, their sum against the wall time shows
  whether the planner threads use more than one core.

Percentiles are numpy's (linear interpolation), over the streams that got
there; with a handful of samples (N = 1) p99 is close to the maximum.

Bounds: every stream has a timeout (``--stream-timeout``, 60 s), every other
request 10 s, the whole run a cap (``--total-timeout``, 240 s) after which the
current phase is cancelled (its row is marked ``truncated``) and no further
phase starts; the server subprocess is terminated in a ``finally`` block. On a
2-core machine the defaults (1, 8, 32, 64 clients x 3 streams on 512 x 512)
took 50 to 100 s a run (the times vary from run to run by up to 2x there).

Output: the machine and load average, then one row per N, printed and written
to ``bench/results/service_load.csv`` (and the whole printout to
``bench/results/service_load.txt``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import functools
import io
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
from health import SLOW_HEALTH_S, health_pollers
from httpx_sse import aconnect_sse
from maps import describe_machine, random_pairs, synthetic_grid

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from redis_server import redis_server  # noqa: E402  (the tests' real redis-server)

RESULTS = Path(__file__).resolve().parent / "results"
HOST = "127.0.0.1"
REQUEST_TIMEOUT_S = 10.0
STARTUP_TIMEOUT_S = 60.0

Pair = tuple[tuple[int, int], ...]


# ------------------------------------------------------------------------ the server


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((HOST, 0))
        return int(sock.getsockname()[1])


def start_server(
    port: int, cap: int, workers: int, store_url: str | None, data_dir: Path, log_file
) -> subprocess.Popen:
    """``qtree-planner serve`` on 127.0.0.1:port, with the planning slots, workers and store set."""
    env = dict(
        os.environ,
        QTREE_MAX_CONCURRENT_PLANS=str(cap),
        QTREE_MAX_QUEUED_PLANS=str(cap),
        QTREE_WORKERS=str(workers),
        QTREE_DATA_DIR=str(data_dir),
    )
    if store_url is not None:
        env["QTREE_STORE_URL"] = store_url
    command = [sys.executable, "-m", "app.cli", "serve", "--host", HOST, "--port", str(port)]
    return subprocess.Popen(
        command, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=log_file, stderr=log_file
    )


def stop_server(proc: subprocess.Popen) -> int | None:
    """Terminate the server (SIGTERM, then SIGKILL after 10 s); its exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return proc.returncode


async def wait_ready(client: httpx.AsyncClient, url: str, proc: subprocess.Popen) -> float:
    """Seconds until ``/readyz`` answers 200; raises if the server exits or takes too long."""
    began = time.perf_counter()
    while time.perf_counter() - began < STARTUP_TIMEOUT_S:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with code {proc.returncode} while starting")
        with contextlib.suppress(httpx.TransportError):
            response = await client.get(f"{url}/readyz", timeout=2.0)
            if response.status_code == 200:
                return time.perf_counter() - began
        await asyncio.sleep(0.1)
    raise RuntimeError(f"/readyz did not answer 200 within {STARTUP_TIMEOUT_S:.0f} s")


# --------------------------------------------------------------------------- streams


@dataclass
class StreamResult:
    """One plan stream as the client saw it."""

    status: int | None = None
    first_s: float | None = None
    optimal_s: float | None = None
    events: int = 0
    data_bytes: int = 0
    error: str | None = None  # None: a complete stream (optimal refinement, then done)


async def one_stream(
    client: httpx.AsyncClient, map_id: str, pair: Pair, timeout_s: float, base_url: str = ""
) -> StreamResult:
    """Stream one plan; never raises (except cancellation), every failure is in ``error``."""
    (sr, sc), (gr, gc) = pair
    params = {"start": f"{sr},{sc}", "goal": f"{gr},{gc}"}
    result = StreamResult()
    done = False
    began = time.perf_counter()
    try:
        async with asyncio.timeout(timeout_s):
            async with aconnect_sse(
                client, "GET", f"{base_url}/maps/{map_id}/plan/stream", params=params
            ) as source:
                result.status = source.response.status_code
                if result.status == 503:
                    result.error = "503"
                    return result
                if result.status != 200:
                    result.error = f"http {result.status}"
                    return result
                async for sse in source.aiter_sse():
                    now = time.perf_counter() - began
                    if sse.event == "refinement":
                        result.events += 1
                        result.data_bytes += len(sse.data)
                        if result.first_s is None:
                            result.first_s = now
                        # The service's JSON is compact; a substring spares parsing 11 MB.
                        if '"optimal":true' in sse.data and result.optimal_s is None:
                            result.optimal_s = now
                    elif sse.event == "done":
                        done = True
                        break
                    elif sse.event == "error":
                        result.error = "error event"
                        return result
    except TimeoutError:
        result.error = "timeout"
        return result
    except (httpx.HTTPError, ValueError, KeyError) as exc:  # transport, SSE, JSON
        result.error = f"exception {type(exc).__name__}"
        return result
    if not done:
        result.error = "ended without done"
    elif result.optimal_s is None:
        result.error = "done without optimal"
    return result


async def run_client(
    client: httpx.AsyncClient,
    map_id: str,
    pairs: list[Pair],
    timeout_s: float,
    out: list[StreamResult],
) -> None:
    """One client (its own connection pool): its streams one after the other, into ``out``."""
    for pair in pairs:
        out.append(await one_stream(client, map_id, pair, timeout_s))


# ---------------------------------------------------------------------------- phases


@dataclass
class Row:
    clients: int
    streams: int = 0
    ok: int = 0
    busy: int = 0
    errors: int = 0
    first_ms: tuple[float, float] = (float("nan"), float("nan"))
    optimal_ms: tuple[float, float] = (float("nan"), float("nan"))
    events: int = 0
    data_bytes: int = 0
    wall_s: float = float("nan")
    server_cpu_s: float = float("nan")
    client_cpu_s: float = float("nan")
    health_ms: tuple[float, float] = (float("nan"), float("nan"))
    health_polls: int = 0
    health_failures: Counter = field(default_factory=Counter)
    health_slow: int = 0
    health_max_ms: float = float("nan")
    truncated: bool = False
    error_kinds: Counter = field(default_factory=Counter)

    @property
    def events_per_s(self) -> float:
        return self.events / self.wall_s if self.wall_s > 0 else float("nan")


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` and its live children so far (Linux /proc).

    The service is a web process and its planner processes; a child that died
    meanwhile takes its CPU with it (there are none in a run without errors).
    """
    total = 0.0
    pids = [pid]
    with contextlib.suppress(OSError):
        pids += [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    for each in pids:
        try:
            fields = Path(f"/proc/{each}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def p50_p99_ms(values_s: list[float]) -> tuple[float, float]:
    if not values_s:
        return (float("nan"), float("nan"))
    p50, p99 = np.percentile(np.asarray(values_s) * 1000.0, [50, 99])
    return (float(p50), float(p99))


async def run_phase(
    base_urls: list[str],
    map_id: str,
    n_clients: int,
    pairs: list[Pair],
    per_client: int,
    stream_timeout_s: float,
    health_interval_s: float,
    budget_s: float,
    server_pids: list[int],
) -> Row:
    """N concurrent clients spread over the replicas, plus a health poller on each; cancelled
    after ``budget_s``."""
    row = Row(clients=n_clients)
    results: list[StreamResult] = []
    timeout = httpx.Timeout(REQUEST_TIMEOUT_S, read=min(stream_timeout_s, budget_s))
    # Made before the clock starts: an AsyncClient takes about 20 ms of CPU to make
    # (its TLS context), which would delay the streams already sent.
    pools = [
        httpx.AsyncClient(base_url=base_urls[i % len(base_urls)], timeout=timeout, trust_env=False)
        for i in range(n_clients)
    ]
    with health_pollers(base_urls, health_interval_s) as polls:
        clients = [
            asyncio.create_task(
                run_client(
                    pools[i],
                    map_id,
                    pairs[i * per_client : (i + 1) * per_client],
                    min(stream_timeout_s, budget_s),
                    results,
                )
            )
            for i in range(n_clients)
        ]
        server_cpu = sum(process_cpu_s(pid) for pid in server_pids)
        client_cpu = time.process_time()
        began = time.perf_counter()
        _, pending = await asyncio.wait(clients, timeout=budget_s)
        row.wall_s = time.perf_counter() - began
        row.server_cpu_s = sum(process_cpu_s(pid) for pid in server_pids) - server_cpu
        row.client_cpu_s = time.process_time() - client_cpu
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
    await asyncio.gather(*(pool.aclose() for pool in pools))
    row.truncated = bool(pending)

    for task in clients:
        if not task.cancelled() and task.exception() is not None:
            row.error_kinds[f"client {type(task.exception()).__name__}"] += 1
    unfinished = n_clients * per_client - len(results)
    if unfinished:
        kind = "cancelled (run cap)" if pending else "not run (client failed)"
        row.error_kinds[kind] += unfinished
        row.errors += unfinished
    row.streams = n_clients * per_client
    for res in results:
        row.events += res.events
        row.data_bytes += res.data_bytes
        if res.error is None:
            row.ok += 1
        elif res.error == "503":
            row.busy += 1
        else:
            row.errors += 1
            row.error_kinds[res.error] += 1
    row.first_ms = p50_p99_ms([r.first_s for r in results if r.first_s is not None])
    row.optimal_ms = p50_p99_ms([r.optimal_s for r in results if r.optimal_s is not None])
    row.health_ms = p50_p99_ms(polls.latencies_s)
    row.health_polls = len(polls.latencies_s) + polls.failures.total()
    row.health_failures = polls.failures
    row.health_slow = sum(1 for t in polls.latencies_s if t > SLOW_HEALTH_S)
    row.health_max_ms = max(polls.latencies_s, default=float("nan")) * 1000.0
    return row


# ---------------------------------------------------------------------------- report

COLUMNS = (
    ("clients", "N", "{:>4d}"),
    ("streams", "streams", "{:>7d}"),
    ("ok", "ok", "{:>5d}"),
    ("busy_503", "503", "{:>4d}"),
    ("errors", "errors", "{:>6d}"),
    ("first_p50_ms", "first p50", "{:>9.1f}"),
    ("first_p99_ms", "first p99", "{:>9.1f}"),
    ("optimal_p50_ms", "opt p50", "{:>8.1f}"),
    ("optimal_p99_ms", "opt p99", "{:>8.1f}"),
    ("events", "events", "{:>6d}"),
    ("wall_s", "wall s", "{:>6.2f}"),
    ("events_per_s", "events/s", "{:>8.1f}"),
    ("server_cpu_s", "srv cpu", "{:>7.1f}"),
    ("client_cpu_s", "cli cpu", "{:>7.1f}"),
    ("healthz_p50_ms", "hz p50", "{:>7.1f}"),
    ("healthz_p99_ms", "hz p99", "{:>7.1f}"),
    ("healthz_max_ms", "hz max", "{:>7.1f}"),
    ("healthz_polls", "hz n", "{:>5d}"),
    ("healthz_over_1s", "hz >1s", "{:>6d}"),
    ("healthz_failures", "hz fail", "{:>7d}"),
    ("truncated", "trunc", "{!s:>5}"),
)


def row_values(row: Row) -> dict[str, object]:
    return {
        "clients": row.clients,
        "streams": row.streams,
        "ok": row.ok,
        "busy_503": row.busy,
        "errors": row.errors,
        "first_p50_ms": row.first_ms[0],
        "first_p99_ms": row.first_ms[1],
        "optimal_p50_ms": row.optimal_ms[0],
        "optimal_p99_ms": row.optimal_ms[1],
        "events": row.events,
        "wall_s": row.wall_s,
        "events_per_s": row.events_per_s,
        "server_cpu_s": row.server_cpu_s,
        "client_cpu_s": row.client_cpu_s,
        "healthz_p50_ms": row.health_ms[0],
        "healthz_p99_ms": row.health_ms[1],
        "healthz_max_ms": row.health_max_ms,
        "healthz_polls": row.health_polls,
        "healthz_over_1s": row.health_slow,
        "healthz_failures": row.health_failures.total(),
        "truncated": row.truncated,
    }


def table_lines(rows: list[Row]) -> list[str]:
    widths = [len(f.format(row_values(Row(clients=0))[key])) for key, _, f in COLUMNS]
    header = "  ".join(title.rjust(w) for (_, title, _), w in zip(COLUMNS, widths, strict=True))
    lines = [header, "-" * len(header)]
    for row in rows:
        values = row_values(row)
        lines.append("  ".join(f.format(values[key]) for key, _, f in COLUMNS))
    return lines


def write_csv(path: Path, rows: list[Row]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as out:
        writer = csv.DictWriter(out, fieldnames=[key for key, _, _ in COLUMNS])
        writer.writeheader()
        for row in rows:
            values = row_values(row)
            writer.writerow(
                {k: (f"{v:.3f}" if isinstance(v, float) else v) for k, v in values.items()}
            )


# ------------------------------------------------------------------------------ main


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 8, 32, 64])
    parser.add_argument("--streams-per-client", type=int, default=3)
    parser.add_argument("--size", type=int, default=512, help="side of the synthetic grid")
    parser.add_argument("--seed", type=int, default=0, help="seed of the grid and of the pairs")
    parser.add_argument(
        "--cap", type=int, default=None, help="QTREE_MAX_CONCURRENT_PLANS (default: max N)"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="QTREE_WORKERS (default: CPUs / replicas)"
    )
    parser.add_argument(
        "--replicas",
        type=int,
        default=1,
        help="services on one redis-server (QTREE_STORE_URL), the clients spread over them",
    )
    parser.add_argument("--stream-timeout", type=float, default=60.0, help="seconds per stream")
    parser.add_argument("--total-timeout", type=float, default=240.0, help="seconds, whole run")
    parser.add_argument("--health-interval", type=float, default=0.05, help="seconds")
    parser.add_argument("--csv", type=Path, default=RESULTS / "service_load.csv")
    parser.add_argument("--txt", type=Path, default=RESULTS / "service_load.txt")
    args = parser.parse_args(argv)
    if min(args.clients) < 1 or args.streams_per_client < 1 or args.replicas < 1:
        parser.error("--clients, --streams-per-client and --replicas must be >= 1")
    if args.workers is None:
        args.workers = max(1, len(os.sched_getaffinity(0)) // args.replicas)
    return args


async def run(args: argparse.Namespace, say) -> list[Row]:
    run_began = time.perf_counter()

    def remaining() -> float:
        return args.total_timeout - (time.perf_counter() - run_began)

    cap = args.cap or max(args.clients)
    occ = synthetic_grid(args.size, args.seed)
    per_client = args.streams_per_client
    pairs = random_pairs(occ, max(args.clients) * per_client + 1, args.seed)
    warm_pair, pairs = pairs[-1], pairs[:-1]
    ports = [free_port() for _ in range(args.replicas)]
    base_urls = [f"http://{HOST}:{port}" for port in ports]
    say(
        f"grid: synthetic_grid({args.size}, seed={args.seed}), "
        f"{float((occ > 0.5).mean()):.1%} cells with p > 0.5; "
        f"{len(pairs)} pairs (random_pairs, seed={args.seed}) + 1 warm-up"
    )
    store = "one redis-server (QTREE_STORE_URL)" if args.replicas > 1 else "the directory store"
    say(
        f"server: {args.replicas} x {sys.executable} -m app.cli serve --host {HOST} "
        f"--port {' / '.join(map(str, ports))}, QTREE_WORKERS={args.workers}, "
        f"QTREE_MAX_CONCURRENT_PLANS={cap}, QTREE_MAX_QUEUED_PLANS={cap}, {store}"
    )
    say(
        f"clients: {' '.join(map(str, args.clients))} x {per_client} streams each"
        + (", spread over the replicas" if args.replicas > 1 else "")
        + f"; stream timeout {args.stream_timeout:.0f} s, run cap {args.total_timeout:.0f} s, "
        f"healthz every {args.health_interval * 1000:.0f} ms"
        + (" on each replica" if args.replicas > 1 else "")
    )
    rows: list[Row] = []
    with contextlib.ExitStack() as stack:
        store_url = stack.enter_context(redis_server()) if args.replicas > 1 else None
        procs = []
        for port in ports:
            data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="qtree-")))
            log_file = stack.enter_context(tempfile.TemporaryFile("w+"))
            proc = start_server(port, cap, args.workers, store_url, data_dir, log_file)
            stack.callback(stop_and_say, proc, say)
            stack.push(functools.partial(tail_on_error, log_file, say))
            procs.append(proc)
        async with httpx.AsyncClient(timeout=REQUEST_TIMEOUT_S, trust_env=False) as client:
            for url, proc in zip(base_urls, procs, strict=True):
                say(f"server {url} ready after {await wait_ready(client, url, proc):.2f} s")
            buffer = io.BytesIO()
            np.save(buffer, occ)
            began = time.perf_counter()
            response = await client.post(
                f"{base_urls[0]}/maps",
                files={"file": (f"synthetic-{args.size}.npy", buffer.getvalue())},
            )
            if response.status_code != 201:
                raise RuntimeError(f"POST /maps: {response.status_code} {response.text}")
            map_id = response.json()["id"]
            say(
                f"uploaded map {map_id} to {base_urls[0]}: {buffer.tell() / 1e6:.1f} MB .npy "
                f"in {time.perf_counter() - began:.2f} s (stored and prepared)"
            )
            for url in base_urls:
                # On another replica the first stream prepares the map there first.
                warm = await one_stream(client, map_id, warm_pair, args.stream_timeout, url)
                if warm.error is not None:
                    raise RuntimeError(f"the warm-up stream on {url} failed: {warm.error}")
                say(
                    f"warm-up stream {warm_pair} on {url}: {warm.events} refinements, "
                    f"first {warm.first_s * 1000:.0f} ms, optimal {warm.optimal_s * 1000:.0f} ms"
                )
        for n in args.clients:
            budget = remaining()
            if budget <= 1.0:
                say(f"run cap of {args.total_timeout:.0f} s reached: N={n} and later skipped")
                break
            row = await run_phase(
                base_urls,
                map_id,
                n,
                pairs,
                per_client,
                args.stream_timeout,
                args.health_interval,
                budget,
                [proc.pid for proc in procs],
            )
            rows.append(row)
            kinds = ", ".join(f"{k}: {v}" for k, v in sorted(row.error_kinds.items()))
            hz = ", ".join(f"{k}: {v}" for k, v in sorted(row.health_failures.items()))
            load = " ".join(f"{x:.2f}" for x in os.getloadavg())
            say(
                f"  N={n}: {row.ok}/{row.streams} ok, {row.busy} x 503, {row.errors} errors"
                + (f" ({kinds})" if kinds else "")
                + f", {row.wall_s:.1f} s, {row.data_bytes / 1e6:.1f} MB of refinements"
                + (f", healthz failures ({hz})" if hz else "")
                + f"; load average {load}"
            )
            for proc in procs:
                if proc.poll() is not None:
                    raise RuntimeError(f"a server exited with code {proc.returncode}")
    return rows


def stop_and_say(proc: subprocess.Popen, say) -> None:
    code = stop_server(proc)
    # uvicorn re-raises the SIGTERM it handled, so a clean stop is -15.
    say(f"server {proc.pid} stopped (exit code {code})")


def tail_on_error(log_file, say, failure: type | None, *_: object) -> bool:
    """Print the tail of a server's log when the run failed (an exit callback)."""
    if failure is None:
        return False
    log_file.flush()
    log_file.seek(0)
    tail = log_file.read().splitlines()[-20:]
    say("server log (last lines):\n" + "\n".join("  " + line for line in tail))
    return False


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    lines: list[str] = []

    def say(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    for line in describe_machine():
        say(line)
    rows = asyncio.run(run(args, say))
    say("")
    say(
        "times in ms from the request sent; first = first refinement, opt = optimal "
        "refinement; events/s = refinements received / wall; cpu = user + system s of the "
        "server process and of this client process during the phase; hz = GET /healthz"
    )
    for line in table_lines(rows):
        say(line)
    write_csv(args.csv, rows)
    args.txt.parent.mkdir(parents=True, exist_ok=True)
    args.txt.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.csv} and {args.txt}")


if __name__ == "__main__":
    main()
