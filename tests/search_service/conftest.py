"""Fixtures of the search-service tests: fresh Postgres databases, the scripted site, the whole stack.

Every database, queue and cache namespace is created under a unique name and removed afterwards,
so these tests can run beside anyone else's on the same servers.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy.orm import Session, sessionmaker

from common.db import make_engine, session_factory
from tests.search_service.databases import create_database, drop_database
from tests.search_service.harness import Stack, build_stack
from tests.search_service.scripted_site import Script, Site, load_site


@pytest.fixture
def empty_pg_url() -> Iterator[str]:
    url = create_database(migrate=False)
    yield url
    drop_database(url)


@pytest.fixture
def pg_url() -> Iterator[str]:
    url = create_database()
    yield url
    drop_database(url)


@pytest.fixture
def sessions(pg_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(pg_url)
    yield session_factory(engine)
    engine.dispose()


@pytest.fixture(scope="session")
def site(fixtures_dir: Path) -> Site:
    return load_site(fixtures_dir)


@pytest.fixture
def make_stack(tmp_path: Path) -> Iterator[Callable[..., Stack]]:
    """``make_stack(script, services=None, **search_settings)``: the running stack (no worker until
    started); ``services`` replaces a scripted model service by the test's own URL."""
    with ExitStack() as exit_stack:

        def make(script: Script, services: dict[str, str] | None = None, **search: Any) -> Stack:
            return build_stack(script, tmp_path, exit_stack, services=services, **search)

        yield make
