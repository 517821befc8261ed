"""``GET /healthz`` polled from processes of their own while a benchmark loads the service.

A poller in the load generator's process would share its GIL and event loop
(busy sending bodies, parsing streams), and its delays would be counted as
the service's; a spawned process measures the service alone.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.synchronize import Event as EventType

import httpx

POLL_TIMEOUT_S = 30.0


@dataclass
class HealthPolls:
    latencies_s: list[float] = field(default_factory=list)
    failures: Counter = field(default_factory=Counter)


SLOW_HEALTH_S = 1.0
"""A poll slower than this counts as slow (Kubernetes' default probe ``timeoutSeconds``)."""


def poll_health(
    base_url: str, interval_s: float, started: EventType, stop: EventType, out: Connection
) -> None:
    """``GET /healthz`` on a fixed ``interval_s`` schedule, one at a time, until ``stop``.

    It runs in a process of its own, so the load generator's event loop (busy
    parsing the streams) does not delay the polls: the latencies are the
    service's. A poll that outlasts its tick delays the next one, which then
    starts at once; the ticks it covered are skipped, not caught up, so the
    poller never adds more than one request to the server's load. Sends
    ``(latencies, failures)`` on ``out`` when stopped.
    """
    polls = HealthPolls()
    with httpx.Client(base_url=base_url, timeout=POLL_TIMEOUT_S, trust_env=False) as client:
        client.get("/healthz")  # connected before the phase begins
        started.set()
        next_at = time.perf_counter()
        while not stop.is_set():
            began = time.perf_counter()
            try:
                response = client.get("/healthz")
                if response.status_code == 200:
                    polls.latencies_s.append(time.perf_counter() - began)
                else:
                    polls.failures[f"http {response.status_code}"] += 1
            except httpx.HTTPError as exc:
                polls.failures[type(exc).__name__] += 1
            next_at = max(next_at + interval_s, time.perf_counter())
            stop.wait(max(0.0, next_at - time.perf_counter()))
    out.send((polls.latencies_s, dict(polls.failures)))


@contextlib.contextmanager
def health_pollers(base_urls: list[str], interval_s: float) -> Iterator[HealthPolls]:
    """A polling process per replica while the block runs; their polls, filled in at its end."""
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    polls = HealthPolls()
    running = []
    for url in base_urls:
        started = context.Event()
        receive, send = context.Pipe(duplex=False)
        process = context.Process(
            target=poll_health, args=(url, interval_s, started, stop, send), daemon=True
        )
        process.start()
        running.append((process, started, receive))
    for _, started, _ in running:
        started.wait(60)
    try:
        yield polls
    finally:
        stop.set()
        for process, _, receive in running:
            latencies, failures = receive.recv()
            polls.latencies_s += latencies
            polls.failures.update(failures)
            process.join(10)
