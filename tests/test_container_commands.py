"""What the container image does, checked without Docker.

The image cannot be built here, so these tests replay its steps on the host:
the files the Dockerfile COPYs are staged into a build context, the project is
installed non-editable from there into a fresh virtual environment, and the
Dockerfile's CMD (and HEALTHCHECK) are run from a folder outside the checkout,
so the installed package is what gets imported.
"""

import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import venv
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DOCKERFILE = REPO / "Dockerfile"

INSTALL_TIMEOUT_S = 900
STARTUP_TIMEOUT_S = 60
SHUTDOWN_TIMEOUT_S = 10


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, with comments dropped and continuations joined."""
    instructions: list[tuple[str, str]] = []
    pending = ""
    for raw in DOCKERFILE.read_text().splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        pending += line
        keyword, _, rest = pending.strip().partition(" ")
        instructions.append((keyword.upper(), rest.strip()))
        pending = ""
    assert not pending, "Dockerfile ends inside a continued line"
    return instructions


def instruction(name: str) -> str:
    found = [args for keyword, args in dockerfile_instructions() if keyword == name]
    assert len(found) == 1, f"expected exactly one {name} in the Dockerfile, found {len(found)}"
    return found[0]


def dockerfile_env() -> dict[str, str]:
    env: dict[str, str] = {}
    for keyword, args in dockerfile_instructions():
        if keyword == "ENV":
            for item in shlex.split(args):
                key, sep, value = item.partition("=")
                assert sep, f"use the ENV key=value form: {args!r}"
                env[key] = value
    return env


def as_container_init() -> None:
    """Give the child the signal semantics of a container's PID 1 (exec-form CMD).

    After its graceful shutdown, uvicorn restores the signal's previous handler
    and re-raises the signal on itself. In the container the CMD is PID 1, and
    the kernel drops a signal that PID 1 sends itself without a handler, so the
    process exits 0 (``docker stop`` sees 0). On a plain host the re-raise
    would kill it (exit -15); ignoring SIGTERM as the inherited disposition
    reproduces the PID 1 outcome without a PID namespace. uvicorn still
    installs its own SIGTERM handler, so the graceful path is what is tested.
    """
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def run(cmd: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert proc.returncode == 0, (
        f"{cmd} failed ({proc.returncode})\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    )
    return proc


@pytest.fixture(scope="module")
def build_context(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The files the Dockerfile COPYs, staged the way the image build sees them."""
    context = tmp_path_factory.mktemp("build-context")
    for keyword, args in dockerfile_instructions():
        if keyword != "COPY":
            continue
        assert not args.startswith("["), "only the plain COPY form is replayed here"
        *sources, dest = shlex.split(args)
        assert not any(s.startswith("--") for s in sources), "COPY flags are not replayed"
        assert not dest.startswith("/"), "COPY into the WORKDIR (relative dest) is replayed"
        for source in sources:
            src = REPO / source
            assert src.exists(), f"COPY source {source} missing from the checkout"
            if src.is_dir():  # Docker copies a folder's contents into dest
                shutil.copytree(
                    src,
                    context / dest,
                    dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns("__pycache__", "*.py[cod]", "*.egg-info"),
                )
            else:
                into_dir = dest.endswith("/") or len(sources) > 1
                target = context / dest / src.name if into_dir else context / dest
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, target)
    return context


@pytest.fixture(scope="module")
def installed_venv(build_context: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh virtual environment with the project pip-installed non-editable."""
    env_dir = tmp_path_factory.mktemp("image-venv") / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    python = env_dir / "bin" / "python"
    started = time.monotonic()
    # --no-compile: the image's pip byte-compiles, but what is tested here is what is
    # installed and run, and byte-compiling every dependency takes a third of the install.
    install = [str(python), "-m", "pip", "install", "--no-compile", str(build_context)]
    run(install, timeout=INSTALL_TIMEOUT_S)
    print(f"pip install into the fresh venv took {time.monotonic() - started:.1f} s")
    return env_dir


def test_wheel_ships_both_packages(build_context: Path, tmp_path: Path) -> None:
    wheel_dir = tmp_path / "wheels"
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-w",
            str(wheel_dir),
            str(build_context),
        ],
        timeout=INSTALL_TIMEOUT_S,
    )
    (wheel,) = wheel_dir.glob("qtree_planner-0.1.0-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "app/web/app.py" in names
    assert "app/worker/loop.py" in names
    assert "app/cli/__init__.py" in names
    assert "app/web/static/index.html" in names
    assert "planner_core/__init__.py" in names
    assert "mapio/__init__.py" in names
    assert not any(name.startswith("tests/") for name in names)
    # Every module of the packages ships (a subfolder without __init__.py would not).
    sources = {
        path.relative_to(build_context).as_posix()
        for package in ("app", "mapio", "planner_core")
        for path in (build_context / package).rglob("*.py")
    }
    assert sources <= names, f"missing from the wheel: {sorted(sources - names)}"


def image_run_commands() -> list[str]:
    """The RUN instructions after the install (the first RUN), as shell commands."""
    runs = [args for keyword, args in dockerfile_instructions() if keyword == "RUN"]
    assert runs and runs[0].startswith("pip install"), runs
    return runs[1:]


def cache_files(cache: Path) -> dict[str, float]:
    """Every file in a numba cache directory, with its modification time."""
    return {str(path.relative_to(cache)): path.stat().st_mtime for path in cache.rglob("*.nb*")}


def test_dockerfile_warms_the_cache_and_its_cmd_serves_and_stops_on_sigterm(
    installed_venv: Path, tmp_path: Path
) -> None:
    bin_dir = installed_venv / "bin"
    assert (bin_dir / "qtree-planner").exists(), "console script not installed"
    workdir = tmp_path / "workdir"  # outside the checkout: no local app/ to import
    workdir.mkdir()
    cache = tmp_path / "numba-cache"
    env = {k: v for k, v in os.environ.items() if k not in {"PYTHONPATH", "VIRTUAL_ENV"}}
    env.update(dockerfile_env())
    assert env["NUMBA_CACHE_DIR"].startswith("/opt/"), "the image keeps its cache in the image"
    env["NUMBA_CACHE_DIR"] = str(cache)
    assert env["QTREE_DATA_DIR"] == "/data", "the image keeps its maps in its volume"
    assert instruction("VOLUME") == "/data"
    env["QTREE_DATA_DIR"] = str(tmp_path / "data")  # as docker run -v mounts it
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"

    # The build's warm-up step, as the image runs it.
    (warm_up,) = image_run_commands()
    run(shlex.split(warm_up), timeout=INSTALL_TIMEOUT_S, cwd=workdir, env=env)
    compiled = cache_files(cache)
    assert compiled, "the warm-up wrote nothing to NUMBA_CACHE_DIR"

    cmd = json.loads(instruction("CMD"))
    assert cmd == ["qtree-planner", "serve"], cmd
    assert env["QTREE_PORT"] == "8000", "EXPOSE/HEALTHCHECK assume port 8000"
    port = free_port()
    env["QTREE_PORT"] = str(port)  # as docker run -p maps it
    env["QTREE_HOST"] = "127.0.0.1"

    log_path = tmp_path / "server.log"
    with log_path.open("w") as log:
        server = subprocess.Popen(
            cmd,
            cwd=workdir,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=as_container_init,
        )
    try:
        base = f"http://127.0.0.1:{port}"
        assert wait_for(f"{base}/healthz", server, log_path) == {"status": "ok"}
        assert wait_for(f"{base}/readyz", server, log_path) == {"status": "ready"}

        # The image's HEALTHCHECK command, pointed at this port.
        health_args = instruction("HEALTHCHECK")
        health_cmd = json.loads(health_args[health_args.index("CMD") + len("CMD") :].strip())
        assert health_cmd[0] == "python", health_cmd
        health_cmd = [
            str(bin_dir / "python"),
            *(a.replace(":8000/", f":{port}/") for a in health_cmd[1:]),
        ]
        run(health_cmd, timeout=10, cwd=workdir, env=env)

        url = f"{base}/maps/demo/plan/stream?start=4,4&goal=123,123"
        with urllib.request.urlopen(url, timeout=60) as response:
            body = response.read().decode()
        assert "event: done" in body and '"reason":"optimal"' in body
        # Patches, a wall and then a door (both kinds), and a stream on the patched map.
        for top, value in ((40, 1.0), (30, 0.0)):
            patch = json.dumps({"top": top, "left": 10, "values": [[value] * 12]}).encode()
            request = urllib.request.Request(
                f"{base}/maps/demo",
                data=patch,
                method="PATCH",
                headers={"Content-Type": "application/json"},
            )
            with urllib.request.urlopen(request, timeout=60) as response:
                assert response.status == 200
        with urllib.request.urlopen(url, timeout=60) as response:
            body = response.read().decode()
        assert '"map_version":3' in body and '"reason":"optimal"' in body

        server.send_signal(signal.SIGTERM)
        try:
            returncode = server.wait(timeout=SHUTDOWN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"server still running {SHUTDOWN_TIMEOUT_S} s after SIGTERM")
        log_text = log_path.read_text()
        assert returncode == 0, f"exit code {returncode}:\n{log_text}"
        messages = [json.loads(line)["msg"] for line in log_text.splitlines()]
        assert "Application shutdown complete." in messages, log_text
        # Start-up, the streams and the patches compiled nothing the build had not: warm.
        assert cache_files(cache) == compiled, "the service compiled kernels the warm-up missed"
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()


def wait_for(url: str, server: subprocess.Popen, log_path: Path) -> object:
    """The JSON body of the first 200 from ``url``, polling while the server starts."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        assert server.poll() is None, f"server exited early:\n{log_path.read_text()}"
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                return json.loads(response.read())
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.25)
    pytest.fail(f"{url} never answered 200:\n{log_path.read_text()}")
