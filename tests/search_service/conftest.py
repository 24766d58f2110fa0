"""Fixtures of the search-service tests: a fresh Postgres database per test (migrated with Alembic).

Every database is created under a unique name and dropped afterwards, so these tests can run
beside anyone else's on the same server.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator

import psycopg
import pytest
from sqlalchemy.orm import Session, sessionmaker

from common.db import make_engine, session_factory
from common.db.migrate import upgrade

PG_ADMIN = os.environ.get("WEBSYNTH_TEST_PG_ADMIN", "postgresql://postgres@127.0.0.1:5432/test")
PG_BASE = os.environ.get("WEBSYNTH_TEST_PG_BASE", "postgresql+psycopg://postgres@127.0.0.1:5432")


def _admin(sql: str) -> None:
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(sql)


def create_database(migrate: bool = True) -> str:
    """A new, uniquely named database (migrated to head unless told otherwise); returns its URL."""
    name = f"websynth_test_{uuid.uuid4().hex[:12]}"
    _admin(f'CREATE DATABASE "{name}"')
    url = f"{PG_BASE}/{name}"
    if migrate:
        upgrade(url)
    return url


def drop_database(url: str) -> None:
    name = url.rsplit("/", 1)[1]
    _admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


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
