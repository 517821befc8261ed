"""The service as a browser sees it: the API docs work offline, and CORS is opt-in.

Through the ASGI app in process, like the other service tests.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from html.parser import HTMLParser
from urllib.parse import urljoin, urlsplit

import pytest
from test_service_maps import Client, serve

from app.settings import Settings

BASE = "http://127.0.0.1"
ALLOWED = "https://lab.example"
REFUSED = "https://elsewhere.example"
CSS_URL = re.compile(r"""url\(\s*['"]?([^'")]+)['"]?\s*\)|@import\s+['"]([^'"]+)['"]""")


class _References(HTMLParser):
    """Every URL an HTML page makes the browser load (src, href, ReDoc's spec-url) or
    names in inline CSS."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self._in_style = tag == "style"
        self.urls += [v for name, v in attrs if name in ("src", "href", "spec-url") and v]

    def handle_data(self, data: str) -> None:
        if self._in_style:
            self.urls += [a or b for a, b in CSS_URL.findall(data)]


def references(html: str) -> list[str]:
    parser = _References()
    parser.feed(html)
    # Script text too: the pages build their UIs from a URL passed to a loader.
    scripts = re.findall(r"<script[^>]*>(.*?)</script>", html, flags=re.S)
    quoted = [
        u for text in scripts for u in re.findall(r"""['"](https?://[^'"]+|/[^'"]*)['"]""", text)
    ]
    return parser.urls + quoted


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_api_docs_load_nothing_from_another_host(client: Client, page: str) -> None:
    response = client.get(page)
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    urls = references(response.text)
    assert "/openapi.json" in urls
    assets = [u for u in urls if u != "/openapi.json"]
    assert any(u.endswith(".js") for u in assets), urls
    for url in urls:
        absolute = urljoin(BASE + page, url)
        assert urlsplit(absolute).netloc == urlsplit(BASE).netloc, f"{page} references {url}"
        asset = client.get(urlsplit(absolute).path)
        assert asset.status_code == 200, url
        if url.endswith(".css"):
            for a, b in CSS_URL.findall(asset.text):
                ref = a or b
                if not ref.startswith("data:"):
                    assert urlsplit(urljoin(absolute, ref)).netloc == "127.0.0.1", ref
    # Swagger UI's validator badge would load an image from validator.swagger.io.
    assert '"validatorUrl": null' in response.text or page == "/redoc"
    assert "fonts.googleapis" not in response.text


def test_no_cors_headers_by_default(client: Client) -> None:
    preflight = client.request(
        "OPTIONS",
        "/maps/demo/plan/stream",
        headers={"Origin": ALLOWED, "Access-Control-Request-Method": "GET"},
    )
    assert "access-control-allow-origin" not in preflight.headers
    get = client.get("/maps/demo", headers={"Origin": ALLOWED})
    assert get.status_code == 200
    assert "access-control-allow-origin" not in get.headers


@pytest.fixture(scope="module")
def cors_client() -> Iterator[Client]:
    with serve(Settings(cors_origins=f"{ALLOWED}, http://localhost:5173")) as c:
        yield c


def test_cors_origins_setting_is_comma_separated() -> None:
    assert Settings(cors_origins=f"{ALLOWED},  http://localhost:5173 ,").cors_origins == (
        ALLOWED,
        "http://localhost:5173",
    )


def test_preflight_from_an_allowed_origin(cors_client: Client) -> None:
    response = cors_client.request(
        "OPTIONS",
        "/maps/demo/plan/stream",
        headers={
            "Origin": ALLOWED,
            "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "content-type, last-event-id",
        },
    )
    assert response.status_code == 200
    assert response.headers["access-control-allow-origin"] == ALLOWED
    assert "POST" in response.headers["access-control-allow-methods"]
    allowed_headers = response.headers["access-control-allow-headers"].lower()
    assert "content-type" in allowed_headers and "last-event-id" in allowed_headers


def test_preflight_from_a_refused_origin(cors_client: Client) -> None:
    response = cors_client.request(
        "OPTIONS",
        "/maps/demo/plan/stream",
        headers={"Origin": REFUSED, "Access-Control-Request-Method": "GET"},
    )
    assert response.status_code == 400
    assert "access-control-allow-origin" not in response.headers


@pytest.mark.parametrize(("origin", "allowed"), [(ALLOWED, True), (REFUSED, False)])
def test_event_source_get_carries_cors_only_for_allowed_origins(
    cors_client: Client, origin: str, allowed: bool
) -> None:
    # What a browser's EventSource sends: a plain GET with Origin and Accept.
    response = cors_client.get(
        "/maps/demo/plan/stream",
        params={"start": "4,4", "goal": "20,20"},
        headers={"Origin": origin, "Accept": "text/event-stream"},
    )
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/event-stream")
    assert "event: done" in response.text
    if allowed:
        assert response.headers["access-control-allow-origin"] == origin
    else:
        assert "access-control-allow-origin" not in response.headers


def test_cors_exposes_location_to_scripts(cors_client: Client) -> None:
    response = cors_client.post(
        "/maps", json={"occupancy": [[0, 0], [0, 0]]}, headers={"Origin": ALLOWED}
    )
    assert response.status_code == 201
    exposed = response.headers["access-control-expose-headers"].lower()
    assert "location" in exposed and "retry-after" in exposed
