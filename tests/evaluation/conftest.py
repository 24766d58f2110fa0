"""Fixtures of the evaluation tests: one real Chromium per module, fresh migrated Postgres databases,
an evaluation store over them, and settings that keep traces in the test's own folder.

Databases are uniquely named on the shared server and dropped afterwards (the search tests'
helpers), so these tests can run beside anyone else's.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser

from browser_env.launch import ChromiumNotFoundError, find_chromium, launch_chromium
from common.db import make_engine, session_factory
from common.settings import Settings
from evaluation.store import EvalStore
from tests.search_service.databases import create_database, drop_database
from tests.search_service.harness import BROKER


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    try:
        path = find_chromium()
    except ChromiumNotFoundError as exc:
        pytest.fail(f"{exc}. `./websynth test` installs it (apt-get install -y chromium).")
    with launch_chromium(path) as running:
        yield running.browser


@pytest.fixture
def pg_url() -> Iterator[str]:
    url = create_database()
    yield url
    drop_database(url)


@pytest.fixture
def settings(pg_url: str, tmp_path: Path) -> Settings:
    return Settings(_env_file=None, database_url=pg_url, broker_url=BROKER, output_dir=str(tmp_path / "out"))


@pytest.fixture
def store(pg_url: str) -> Iterator[EvalStore]:
    engine = make_engine(pg_url)
    yield EvalStore(session_factory(engine))
    engine.dispose()
