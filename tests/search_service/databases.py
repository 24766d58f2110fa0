"""Uniquely named Postgres databases for tests, created and dropped on the shared server."""

from __future__ import annotations

import os
import uuid

import psycopg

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
