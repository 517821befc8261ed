"""The viewer's routes through the ASGI app: its page and files, the map picture, leaf columns."""

from __future__ import annotations

import fnmatch
import io
import re
import tomllib
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import urljoin, urlsplit

import numpy as np
import pytest
from PIL import Image
from test_service_maps import Client, assert_problem, serve

from app.demo import demo_occupancy
from app.web.routers.viewer import STATIC_DIR

ROOT = Path(__file__).resolve().parent.parent
TEXT_SUFFIXES = {".html", ".js", ".css"}
MEDIA_TYPES = {
    ".html": "text/html",
    ".js": "text/javascript",
    ".css": "text/css",
    ".png": "image/png",
}
# Static imports, dynamic import("...") and module workers of a script.
JS_REFERENCE = re.compile(
    r"""(?:\bfrom\s*|\bimport\s*\(?\s*|\bnew\s+Worker\(\s*)["']([^"']+)["']"""
)


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


class References(HTMLParser):
    """The src and href attributes of a page, in order."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.urls += [value for name, value in attrs if name in ("src", "href") and value]


def references(url: str, body: str, media_type: str) -> list[str]:
    if media_type == "text/html":
        parser = References()
        parser.feed(body)
        found = parser.urls
    elif media_type == "text/javascript":
        found = JS_REFERENCE.findall(body)
    else:
        found = re.findall(r"url\(\s*['\"]?([^'\")]+)", body)
    return [urljoin(url, reference) for reference in found]


# ------------------------------------------------------------------------ page


def test_the_page_is_served_at_the_root(client: Client) -> None:
    response = client.get("/")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    assert response.text == (STATIC_DIR / "index.html").read_text()
    assert re.search(r'<div id="viewer" data-state="idle" data-refinements="0"', response.text)


def test_every_file_the_page_needs_comes_from_the_service(client: Client) -> None:
    """Crawl the page's references (HTML src/href, JS imports and workers, CSS url()): all
    served here."""
    base = "http://127.0.0.1/"
    queue, seen = [base], set()
    while queue:
        url = queue.pop()
        if url in seen:
            continue
        seen.add(url)
        parts = urlsplit(url)
        assert (parts.scheme, parts.netloc) == ("http", "127.0.0.1"), f"{url} is on another host"
        response = client.get(parts.path)
        assert response.status_code == 200, url
        media_type = response.headers["content-type"].split(";")[0]
        if media_type in ("text/html", "text/javascript", "text/css"):
            queue += references(url, response.text, media_type)
    served = {urlsplit(url).path for url in seen}
    # Every file of the viewer is reached from the page: none is dead.
    files = {f"/static/{p.relative_to(STATIC_DIR)}" for p in STATIC_DIR.rglob("*") if p.is_file()}
    assert served == {"/"} | (files - {"/static/index.html"})


def test_static_files_have_their_media_types(client: Client) -> None:
    for path in STATIC_DIR.rglob("*"):
        if path.is_file():
            response = client.get(f"/static/{path.relative_to(STATIC_DIR)}")
            assert response.status_code == 200
            assert response.headers["content-type"].split(";")[0] == MEDIA_TYPES[path.suffix]
            assert response.content == path.read_bytes()


def test_no_viewer_file_names_another_host() -> None:
    for path in STATIC_DIR.rglob("*"):
        if path.suffix in TEXT_SUFFIXES:
            text = path.read_text()
            assert not re.search(r"https?://|//[a-z0-9-]+\.[a-z]", text, re.I), path.name


def test_a_missing_static_file_is_a_404_problem(client: Client) -> None:
    assert_problem(client.get("/static/nope.js"), 404)


def test_the_viewer_files_are_package_data() -> None:
    """A wheel carries every viewer file: each matches a package-data glob of app.web."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = config["tool"]["setuptools"]["package-data"]["app.web"]
    app_dir = STATIC_DIR.parent
    for path in STATIC_DIR.rglob("*"):
        if path.is_file():
            name = str(path.relative_to(app_dir))
            assert any(fnmatch.fnmatch(name, g) for g in globs), f"{name} is not package data"


# ---------------------------------------------------------------------- image


def test_the_map_picture_is_its_grid_in_grey(client: Client) -> None:
    occupancy = [[0.0, 0.25, 1.0], [0.5, 1.0, 0.0]]
    created = client.post("/maps", json={"occupancy": occupancy})
    assert created.status_code == 201
    response = client.get(f"/maps/{created.json()['id']}/image.png")
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/png"
    image = Image.open(io.BytesIO(response.content))
    assert (image.mode, image.size) == ("L", (3, 2))
    np.testing.assert_array_equal(np.asarray(image), [[255, 191, 0], [128, 0, 255]])


def test_the_demo_picture_has_a_pixel_per_cell_row_0_on_top(client: Client) -> None:
    image = Image.open(io.BytesIO(client.get("/maps/demo/image.png").content))
    expected = np.rint(255 * (1 - demo_occupancy())).astype(np.uint8)
    np.testing.assert_array_equal(np.asarray(image), expected)


def test_the_picture_of_an_unknown_map_is_404(client: Client) -> None:
    problem = assert_problem(client.get("/maps/nope/image.png"), 404)
    assert problem["detail"] == "no map with id 'nope'"


def test_openapi_documents_the_picture_and_both_leaf_forms(client: Client) -> None:
    schema = client.get("/openapi.json").json()
    picture = schema["paths"]["/maps/{map_id}/image.png"]["get"]["responses"]
    # FastAPI lists a 422 on every route with a parameter, as on the other map routes;
    # the picture is made by a planner process, so it can be busy (503).
    assert set(picture) == {"200", "404", "422", "503"}
    assert set(picture["200"]["content"]) == {"image/png"}
    assert set(picture["404"]["content"]) == {"application/problem+json"}
    assert "/" not in schema["paths"]
    leaves = schema["paths"]["/maps/{map_id}/abstraction"]["get"]
    forms = leaves["responses"]["200"]["content"]["application/json"]["schema"]["anyOf"]
    assert forms == [
        {"$ref": "#/components/schemas/Abstraction"},
        {"$ref": "#/components/schemas/AbstractionColumns"},
    ]
    (leaf_format,) = [p for p in leaves["parameters"] if p["name"] == "format"]
    assert leaf_format["schema"]["enum"] == ["objects", "columns"]
    assert leaf_format["schema"]["default"] == "objects"
    components = schema["components"]["schemas"]
    assert components["AbstractionColumns"]["examples"]
    assert set(components["LeafColumns"]["properties"]) == {
        "row",
        "col",
        "size",
        "cost",
        "obstacle",
    }


# -------------------------------------------------------------------- columns


@pytest.mark.parametrize(
    "params",
    [{"beta": 200.0, "epsilon": 0.4}, {"beta": 0.5}, {}, {"beta": 34.5, "lambda2": 0.5}],
)
def test_leaf_columns_are_the_leaf_objects_transposed(client: Client, params: dict) -> None:
    objects = client.get("/maps/demo/abstraction", params=params)
    columns = client.get("/maps/demo/abstraction", params={**params, "format": "columns"})
    assert objects.status_code == columns.status_code == 200
    by_object, by_column = objects.json(), columns.json()
    assert set(by_column) == {"beta", "vertices", "compression", "columns"}
    leaves = by_object.pop("leaves")
    table = by_column.pop("columns")
    assert by_column == by_object
    assert list(table) == ["row", "col", "size", "cost", "obstacle"]
    assert all(len(values) == len(leaves) for values in table.values())
    rows = zip(*table.values(), strict=True)
    assert [dict(zip(table, leaf, strict=True)) for leaf in rows] == leaves


@pytest.mark.parametrize("params", [{"beta": 200.0}, {}])
def test_leaf_columns_take_under_half_the_bytes_of_objects(client: Client, params: dict) -> None:
    objects = client.get("/maps/demo/abstraction", params=params)
    columns = client.get("/maps/demo/abstraction", params={**params, "format": "columns"})
    assert columns.json()["vertices"] > 1000
    assert len(columns.content) < len(objects.content) / 2


def test_explicit_objects_format_is_the_default(client: Client) -> None:
    default = client.get("/maps/demo/abstraction", params={"beta": 100})
    explicit = client.get("/maps/demo/abstraction", params={"beta": 100, "format": "objects"})
    assert default.content == explicit.content


def test_an_unknown_leaf_format_is_422(client: Client) -> None:
    problem = assert_problem(client.get("/maps/demo/abstraction?format=rows"), 422)
    assert problem["field"] == "format"
    assert problem["errors"][0]["location"] == "query"
