"""Shared test fixtures. Each area keeps its own conftest in its tests/<area>/ folder."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# CI clones the project with shared/ beside it; the fixtures are read from there, never copied in.
FIXTURES = ROOT.parent / "shared" / "fixtures"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    """The real WebArena fixtures; a missing folder fails the test instead of skipping it."""
    if not FIXTURES.is_dir():
        pytest.fail(f"fixtures not found at {FIXTURES}: clone the project with shared/ beside it")
    return FIXTURES
