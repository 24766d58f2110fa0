"""Fixtures of the browser tests: one real headless Chromium per test module, loopback servers.

Chromium is Debian's package at /usr/bin/chromium (``./websynth test`` installs it when missing);
a machine without it fails these tests with a message saying so, never skips them. Every
observation any test's environment produces goes through :func:`assert_webarena_page`, so "each
observation re-parses and renders back byte for byte" is checked on every page these tests see.
"""

from __future__ import annotations

import os
import re
import uuid
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest
from playwright.sync_api import Browser

from browser_env import BrowserEnv, EnvConfig, Snapshot, StaticServer
from browser_env.launch import ChromiumNotFoundError, find_chromium, launch_chromium
from browser_env.miniwob import serve_miniwob
from common.db.migrate import upgrade
from common.observation import Element, parse_observation

PAGES_DIR = Path(__file__).resolve().parent / "pages"
SITE_HTML = Path(__file__).resolve().parents[2] / "example_site" / "html"
PG_ADMIN = os.environ.get("WEBSYNTH_TEST_PG_ADMIN", "postgresql://postgres@127.0.0.1:5432/test")
PG_BASE = os.environ.get("WEBSYNTH_TEST_PG_BASE", "postgresql+psycopg://postgres@127.0.0.1:5432")

# ../shared/reference/webarena-conventions.md 1.9: checked against every saved WebArena sample.
# Written out here rather than taken from common.observation, so the check is independent of it.
REFERENCE_HEADER_RE = re.compile(r"^Tab \d+(?: \(current\))?: .*$")
REFERENCE_LINE_RE = re.compile(
    r"""^(?P<indent>\t*)\[(?P<id>\d+)\] (?P<role>\S+) """
    r"""(?P<name>'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")(?P<props>.*)$"""
)


def assert_webarena_page(snapshot: Snapshot) -> None:
    """The text is a WebArena page: header, blank line, element lines only; it round-trips."""
    text = snapshot.text
    assert parse_observation(text).render() == text
    assert snapshot.observation.render() == text
    header, blank, tree = text.partition("\n\n")
    assert blank, f"no blank line after the tab header in {text[:200]!r}"
    assert all(REFERENCE_HEADER_RE.match(tab) for tab in re.split(r" \| (?=Tab \d)", header)), header
    lines = tree.split("\n")
    assert all(REFERENCE_LINE_RE.match(line) for line in lines), [
        line for line in lines if not REFERENCE_LINE_RE.match(line)
    ]
    assert all(isinstance(x, Element) for x in snapshot.observation.lines)
    assert lines[0].startswith("[") and " RootWebArea " in lines[0]  # the root, at depth 0


class CheckedEnv(BrowserEnv):
    """The real environment; every observation it makes is checked and kept for inspection."""

    def __init__(self, browser: Browser, config: EnvConfig | None = None) -> None:
        super().__init__(browser, config)
        self.observed: list[Snapshot] = []

    def observe(self, screenshot: bool | None = None) -> Snapshot:
        snapshot = super().observe(screenshot)
        assert_webarena_page(snapshot)
        self.observed.append(snapshot)
        return snapshot


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    try:
        path = find_chromium()
    except ChromiumNotFoundError as exc:
        pytest.fail(f"{exc}. `./websynth test` installs it (apt-get install -y chromium).")
    with launch_chromium(path) as running:
        yield running.browser


@pytest.fixture(scope="module")
def pages_server() -> Iterator[StaticServer]:
    with StaticServer(PAGES_DIR) as server:
        yield server


@pytest.fixture(scope="module")
def site_server() -> Iterator[StaticServer]:
    if not (SITE_HTML / "index.html").is_file():
        pytest.fail(f"the example site's HTML is missing at {SITE_HTML}")
    with StaticServer(SITE_HTML) as server:
        yield server


@pytest.fixture(scope="module")
def miniwob_server() -> Iterator[StaticServer]:
    server = serve_miniwob()
    yield server
    server.stop()


@pytest.fixture
def env(browser: Browser) -> Iterator[CheckedEnv]:
    environment = CheckedEnv(browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
    yield environment
    environment.close()


def _admin(sql: str) -> None:
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(sql)


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A fresh, uniquely named Postgres database migrated to head with the project's Alembic."""
    name = f"websynth_test_{uuid.uuid4().hex[:12]}"
    _admin(f'CREATE DATABASE "{name}"')
    url = f"{PG_BASE}/{name}"
    try:
        upgrade(url)
        yield url
    finally:
        _admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
