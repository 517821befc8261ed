"""app/ is grouped by process: the web process never imports the planner processes' code.

The web process starts its workers by the entry point's name and speaks to
them only in the messages of ``app.protocol``; importing its app factory opens
no store and starts nothing (uvicorn ``--factory`` calls it).
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import app

APP = Path(app.__file__).parent


def imported_modules(path: Path) -> set[str]:
    """Every module a source file imports (absolute names; relative imports resolved)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import"
            names.add(node.module or "")
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_module_of_the_web_process_imports_the_workers_or_the_command_line() -> None:
    web = sorted((APP / "web").rglob("*.py"))
    assert len(web) > 10  # the folder is where this test thinks it is
    for path in web:
        wrong = {
            name for name in imported_modules(path) if name.startswith(("app.worker", "app.cli"))
        }
        assert not wrong, f"{path.relative_to(APP)} imports {sorted(wrong)}"


def test_the_shared_modules_import_no_process_of_their_own() -> None:
    shared = list(APP.glob("*.py"))
    assert {"protocol.py", "answers.py", "schemas.py"} <= {path.name for path in shared}
    for path in shared:
        wrong = {
            name
            for name in imported_modules(path)
            if name.startswith(("app.web", "app.worker", "app.cli"))
        }
        assert not wrong, f"{path.relative_to(APP)} imports {sorted(wrong)}"


def test_importing_the_app_factory_opens_no_store(tmp_path: Path) -> None:
    data = tmp_path / "data"

    def run(code: str) -> None:
        env = {**os.environ, "QTREE_DATA_DIR": str(data)}
        subprocess.run(
            [sys.executable, "-c", code], env=env, cwd=APP.parent, check=True, timeout=120
        )

    run("import app.web.app, app.web.server")
    assert not data.exists()
    run("import app.web.app as m; m.create_app()")  # the factory, called, opens the store
    assert (data / "maps").is_dir()


def test_serving_and_help_import_none_of_the_commands_modules() -> None:
    """The parser (``app.cli.arguments``) is built without ``app.cli.commands``, whose
    imports (the HTTP client, the drawing, the worker's cost tables) only a command needs."""
    code = (
        "import sys, app.cli, app.settings\n"
        "app.cli.build_parser(app.settings.Settings()).parse_args(['serve'])\n"
        "print(sorted(m for m in ('app.cli.commands', 'app.cli.drawing', 'planner_client',"
        " 'httpx', 'app.worker.maps') if m in sys.modules))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=APP.parent, capture_output=True, text=True, timeout=120
    )
    assert (done.returncode, done.stdout.strip()) == (0, "[]"), done.stderr
