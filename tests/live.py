"""A real service process for the tests: started, watched through its JSON logs, stopped;
and the command line run as a process of its own.

One place says how the service is started, so every test that needs a real
server (streams over HTTP, the browser viewer, clients) starts it the same way.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

import app

# Where this process imported the service from: the server imports the same code.
SOURCE_ROOT = Path(app.__file__).parent.parent
STARTUP_TIMEOUT_S = 120
LOG_TIMEOUT_S = 60


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@dataclass
class Server:
    url: str
    process: subprocess.Popen
    logs: list[dict[str, Any]] = field(default_factory=list)
    raw: list[str] = field(default_factory=list)
    changed: threading.Condition = field(default_factory=threading.Condition)

    started_at: float = field(default_factory=time.monotonic)
    not_json: list[str] = field(default_factory=list)

    def read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            with self.changed:
                self.raw.append(line)
                try:
                    entry = json.loads(line)
                except ValueError:
                    self.not_json.append(line)
                else:
                    self.logs.append(entry)
                self.changed.notify_all()

    def child_pids(self) -> list[int]:
        """Process ids of the service's children: planner processes, multiprocessing's helper."""
        pid = self.process.pid
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]

    def worker_pids(self) -> list[int]:
        """Process ids of the service's planner processes."""
        return [pid for pid in self.child_pids() if b"spawn_main" in _command_line(pid)]

    def resident_bytes(self, proportional: bool = False) -> int:
        """Resident memory of the whole service: the web process and its planner processes;
        ``proportional``: each page shared by k processes counted 1/k (PSS), what the
        processes cost together, where the resident sets count a shared page in each."""
        name = "Pss:" if proportional else "Rss:"
        total = 0
        for pid in [self.process.pid, *self.child_pids()]:
            # A child that exits between the listing and the read holds no memory.
            with contextlib.suppress(FileNotFoundError, ProcessLookupError):
                for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                    if line.startswith(name):
                        total += int(line.split()[1]) * 1024
        return total

    def wait_status(self, path: str, status: int, timeout: float = STARTUP_TIMEOUT_S) -> float:
        """Poll ``path`` until it answers ``status``; return seconds since the process started."""
        deadline = time.monotonic() + timeout
        # One client for every poll: each new one builds an SSL context (about 40 ms of
        # CPU), which polling every 20 ms took from the service it waits for.
        with httpx.Client(base_url=self.url, timeout=2) as client:
            while True:
                assert self.process.poll() is None, "server exited:\n" + "".join(self.raw)
                try:
                    if client.get(path).status_code == status:
                        return time.monotonic() - self.started_at
                except httpx.TransportError:
                    pass
                assert time.monotonic() < deadline, f"{path} never answered {status}:\n" + "".join(
                    self.raw[-30:]
                )
                time.sleep(0.02)

    def wait_log(
        self, match: Callable[[dict[str, Any]], bool], after: int = 0, timeout: float = 60
    ) -> dict[str, Any]:
        """The first log entry from index ``after`` on that ``match`` accepts."""
        deadline = time.monotonic() + timeout
        with self.changed:
            while True:
                for entry in self.logs[after:]:
                    if match(entry):
                        return entry
                left = deadline - time.monotonic()
                if left <= 0:
                    tail = "".join(self.raw[-30:])
                    pytest.fail(f"no matching log line within {timeout} s; log tail:\n{tail}")
                self.changed.wait(left)

    def planner_stopped(self, after: int) -> dict[str, Any]:
        """The "planner stopped" entry of the first planner started from log index ``after``."""
        started = self.wait_log(lambda e: e.get("msg") == "planner started", after=after)
        number = started["stream"]
        return self.wait_log(
            lambda e: e.get("msg") == "planner stopped" and e["stream"] == number,
            after=after,
            timeout=LOG_TIMEOUT_S,
        )

    def stream_ended_with_its_request(self, stopped: dict[str, Any], after: int) -> bool:
        """Whether ``stopped`` was logged before the access line of the first stream from ``after``.

        The service logs a stream's end in the request's teardown, so before the
        request's own line, not whenever its event generator is collected.
        """
        request = self.wait_log(
            lambda e: e.get("msg") == "request" and e["path"].endswith("/plan/stream"),
            after=after,
        )
        return self.logs.index(stopped) < self.logs.index(request)

    def wait_idle(self) -> None:
        """Wait until every stream started so far has stopped and its request is logged.

        A stream's access line follows its "planner stopped" line; until it is
        written, a test's next mark would fall between the two.
        """
        deadline = time.monotonic() + LOG_TIMEOUT_S
        while True:
            with self.changed:
                started = {e["stream"] for e in self.logs if e.get("msg") == "planner started"}
                stopped = {e["stream"] for e in self.logs if e.get("msg") == "planner stopped"}
                admitted = sum(
                    e.get("msg") == "request"
                    and e["path"].endswith("/plan/stream")
                    and e["status"] == 200
                    for e in self.logs
                )
            if started <= stopped and admitted >= len(stopped):
                return
            assert time.monotonic() < deadline, (
                f"planners still running: {started - stopped}; "
                f"{len(stopped) - admitted} stream requests not logged"
            )
            time.sleep(0.05)


@contextmanager
def paused(pids: list[int]) -> Iterator[Callable[[], None]]:
    """Processes stopped (SIGSTOP: a planner's messages wait in its pipe, in order) until
    the function yielded is called, or the block ends; calling it again does nothing."""
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)

    def resume() -> None:
        for pid in pids:
            os.kill(pid, signal.SIGCONT)  # a process that runs ignores it

    try:
        yield resume
    finally:
        resume()


def _command_line(pid: int) -> bytes:
    """A process's command line; empty once it has exited (between a listing and the read)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except (FileNotFoundError, ProcessLookupError):
        return b""


@contextmanager
def live_server(ready: bool = True, port: int | None = None, **settings: str) -> Iterator[Server]:
    """A service on a loopback port; ``settings`` are its environment variables.

    With ``ready`` (the default) it is yielded once ``/readyz`` answers 200,
    otherwise as soon as the process runs. ``port`` defaults to a free one;
    giving the port of a service stopped before starts its successor there.
    Unless ``settings`` name one, its data directory is a fresh temporary
    one, removed afterwards.
    """
    with contextlib.ExitStack() as stack:
        if "QTREE_DATA_DIR" not in settings:
            scratch = stack.enter_context(tempfile.TemporaryDirectory(prefix="qtree-live-"))
            settings = {**settings, "QTREE_DATA_DIR": scratch}
        yield stack.enter_context(_serve(settings, ready, port or free_port()))


@contextmanager
def _serve(settings: dict[str, str], ready: bool, port: int) -> Iterator[Server]:
    env = {
        **os.environ,
        "PYTHONPATH": str(SOURCE_ROOT),
        "QTREE_LOG_LEVEL": "info",
        "QTREE_SHUTDOWN_GRACE_SECONDS": "3",
        "QTREE_WORKERS": "1",  # each planner process costs a start and a warm-up
        **settings,
    }
    started_at = time.monotonic()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port", str(port)],
        cwd=SOURCE_ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    srv = Server(url=f"http://127.0.0.1:{port}", process=process, started_at=started_at)
    threading.Thread(target=srv.read_stderr, daemon=True).start()
    try:
        if ready:
            srv.wait_status("/readyz", 200)
        yield srv
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run_command_line(*args: str | Path, timeout: float) -> subprocess.CompletedProcess[str]:
    """``qtree-planner ARGS`` run to its end in a process of its own: its exit status, its
    stdout and its stderr.

    The process is forked from one that imported the command line once (multiprocessing's
    forkserver, preloaded), so a call costs its command and not the second of imports a
    fresh interpreter spends first. The tests that need the interpreter's own ways (a
    terminal, a closed pipe, serving) run ``python -m app.cli`` whole.
    """
    forks = multiprocessing.get_context("forkserver")
    forks.set_forkserver_preload(["app.cli", "app.cli.commands", "live"])
    argv = [str(arg) for arg in args]
    with tempfile.TemporaryDirectory(prefix="qtree-cli-") as scratch:
        out, err = Path(scratch, "stdout"), Path(scratch, "stderr")
        process = forks.Process(target=_command_line_process, args=(argv, str(out), str(err)))
        process.start()
        process.join(timeout)
        if process.exitcode is None:
            process.kill()
            process.join()
            pytest.fail(f"qtree-planner {' '.join(argv)} still ran after {timeout} s")
        return subprocess.CompletedProcess(
            ["qtree-planner", *argv], process.exitcode, out.read_text(), err.read_text()
        )


def _command_line_process(argv: list[str], out: str, err: str) -> None:
    """The forked process: stdout and stderr into files, ``main(argv)``, its exit status as
    the interpreter would give it."""
    from app.cli import main

    os.chdir(SOURCE_ROOT)
    for fd, path in ((1, out), (2, err)):
        handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(handle, fd)
        os.close(handle)
    try:
        main(argv)
        status = 0
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        status = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    except BaseException:
        traceback.print_exc()
        status = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
