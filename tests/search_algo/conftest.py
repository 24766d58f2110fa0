from __future__ import annotations

import pytest

from .site import Site, load_site


@pytest.fixture(scope="session")
def site(fixtures_dir) -> Site:
    return load_site(fixtures_dir)
