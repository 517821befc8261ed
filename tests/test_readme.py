"""The README's promises: its first commands, and its code examples run as printed."""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from live import Server, live_server

README = Path(__file__).resolve().parents[1] / "README.md"


def code_blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def section(title: str) -> str:
    text = README.read_text()
    start = text.index(f"\n### {title}\n")
    after = re.search(r"\n##+ ", text[start + 1 :])  # the next heading; code comments have one #
    return text[start : None if after is None else start + 1 + after.start()]


def test_the_first_two_commands_install_serve_and_test() -> None:
    first, second = code_blocks("bash")[:2]
    assert first.strip() == "pip install . && qtree-planner"
    assert second.strip() == "pip install '.[test]' && pytest"
    before = README.read_text().split("```bash")[0]
    assert before.count("\n") < 10, "the two commands come first"


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    with live_server() as srv:
        yield srv


def test_the_python_stream_example_prints_every_refinement_and_done(server: Server) -> None:
    (example,) = re.findall(r"```python\n(.*?)```", section("The stream from Python"), re.S)
    assert "http://127.0.0.1:8000" in example
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(example.replace("http://127.0.0.1:8000", server.url), {})
    lines = printed.getvalue().splitlines()
    *refinements, done = lines
    assert done.startswith("done {'reason': 'optimal'")
    seqs = [int(line.split()[0]) for line in refinements]
    assert seqs == list(range(1, len(seqs) + 1))
    costs = [float(line.split()[1]) for line in refinements]
    assert costs == sorted(costs, reverse=True)
    assert refinements[-1].endswith("True True")


def test_the_python_client_example_prints_what_the_readme_shows(server: Server) -> None:
    (example,) = re.findall(r"```python\n(.*?)```", section("The Python client"), re.S)
    code = "\n".join(line for line in example.splitlines() if not line.startswith("# "))
    shown = [line[2:] for line in example.splitlines() if line.startswith("# ")]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(code.replace("http://127.0.0.1:8000", server.url), {})

    def untimed(lines: list[str]) -> list[str]:
        return [re.sub(r"[\d.]+ ms", "_ ms", line) for line in lines]

    assert untimed(printed.getvalue().splitlines()) == untimed(shown)


def test_the_voxel_map_example_prints_what_the_readme_shows() -> None:
    (example,) = re.findall(r"```python\n(.*?)```", section("Voxel maps (3-D)"), re.S)
    code = "\n".join(line for line in example.splitlines() if not line.startswith("# "))
    shown = [line[2:] for line in example.splitlines() if line.startswith("# ")]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(code.replace('"tests/data/', f'"{README.parent}/tests/data/'), {})
    assert printed.getvalue().splitlines() == shown
