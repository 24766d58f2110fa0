"""Fixtures of the WebArena evaluator tests: a real Chromium, recorded pages, stand-ins for the sites.

The WebArena sites cannot be reached from here. Where a check reads a live page, the page is a
recorded one served to real Chromium through Playwright's request routing (the browser asks for
``http://gitlab.test/...`` or ``https://www.google.com/`` and gets the recorded HTML), so upstream's
evaluator and ours run their JavaScript on the same DOM. The shopping site's REST API, which the
``shopping_*`` helpers call, is :class:`FakeMagentoRest`: a loopback server answering the three
endpoints they use with recorded data.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, BrowserContext

from browser_env.launch import ChromiumNotFoundError, find_chromium, launch_chromium
from common.llm import ScriptedBackend
from evaluation.webarena.judge import Judge

FIXTURES = Path(__file__).resolve().parents[3].parent / "shared" / "fixtures" / "webarena"


def scripted_judge_reply(messages: list[dict[str, str]]) -> str:
    """A scripted judge (no model): "correct" when the reference's text is in the answer.

    Fuzzy prompts carry ``reference answer:`` / ``student answer:`` lines, N/A prompts
    ``actual unachievable reason:`` / ``reported unachievable reason:``; every comma-separated
    piece of the reference must appear in the answer, case-insensitively.
    """
    text = messages[-1]["content"]
    fields = dict(
        line.split(": ", 1) for line in text.split("\n") if ": " in line and not line.startswith("The ")
    )
    if "reference answer" in fields:
        pieces = [p.strip().lower() for p in fields["reference answer"].split(",") if p.strip()]
        answer = fields.get("student answer", "").lower()
        return "correct" if all(p in answer for p in pieces) else "incorrect"
    actual = fields.get("actual unachievable reason", "").lower()
    reported = fields.get("reported unachievable reason", "").lower()
    return "same" if actual and actual.split()[0] in reported else "different"


def scripted_judge_backend() -> ScriptedBackend:
    return ScriptedBackend(
        lambda messages, *, n, seed, temperature: [scripted_judge_reply(messages)] * n,
        model="scripted-judge",
    )


@pytest.fixture
def judge() -> Iterator[Judge]:
    with Judge(scripted_judge_backend()) as j:
        yield j


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    try:
        path = find_chromium()
    except ChromiumNotFoundError as exc:
        pytest.fail(f"{exc}. `./websynth test` installs it (apt-get install -y chromium).")
    with launch_chromium(path) as running:
        yield running.browser


@pytest.fixture
def recorded_context(browser: Browser) -> Iterator[tuple[BrowserContext, dict[str, str]]]:
    """A context whose requests are answered from ``pages`` (URL prefix -> HTML); others fail."""
    pages: dict[str, str] = {}
    context = browser.new_context(viewport={"width": 1280, "height": 720})

    def answer(route: Any) -> None:
        url = route.request.url
        match = max((p for p in pages if url.startswith(p)), key=len, default=None)
        if match is None:
            route.abort("blockedbyclient")
        else:
            route.fulfill(status=200, content_type="text/html; charset=utf-8", body=pages[match])

    context.route("**/*", answer)
    yield context, pages
    context.close()


class FakeMagentoRest:
    """The shopping site's REST API as the helpers use it, with recorded data (a fake: the real one
    is a Magento deployment). Requires the admin token on the two GET endpoints."""

    TOKEN = "fake-admin-token"

    def __init__(self, reviews: dict[str, list[dict[str, Any]]], latest_order: str = "000000189") -> None:
        self.reviews = reviews
        self.latest_order = latest_order
        self.requests: list[str] = []
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def _send(self, status: int, body: Any) -> None:
                data = json.dumps(body).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self) -> None:
                fake.requests.append(f"POST {self.path}")
                length = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                if self.path == "/rest/default/V1/integration/admin/token" and body == {
                    "username": "admin",
                    "password": "admin1234",
                }:
                    self._send(200, fake.TOKEN)
                else:
                    self._send(401, {"message": "invalid login"})

            def do_GET(self) -> None:
                fake.requests.append(f"GET {self.path}")
                if self.headers.get("Authorization") != f"Bearer {fake.TOKEN}":
                    self._send(401, {"message": "no token"})
                elif self.path.startswith("/rest/V1/orders"):
                    self._send(200, {"items": [{"increment_id": fake.latest_order}]})
                elif self.path.startswith("/rest/V1/products/") and self.path.endswith("/reviews"):
                    self._send(200, fake.reviews.get(self.path.split("/")[4], []))
                else:
                    self._send(404, {"message": "not found"})

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}"

    def __enter__(self) -> FakeMagentoRest:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()
