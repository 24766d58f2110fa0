"""Fixtures of the fault suite: servers of the test's own that it may stop, and the stack on them.

Every fault is injected on an instance the test started (``tests.faults.infra``): its own Redis and
PostgreSQL on free ports, its own RabbitMQ vhost and user. The machine's services are never
stopped, restarted or reconfigured.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest

from common.db.migrate import upgrade
from tests.faults.infra import FAST_RECONCILER, OwnPostgres, OwnRedis, OwnVhost
from tests.search_service.conftest import site  # noqa: F401 (the scripted site, shared)
from tests.search_service.harness import Stack, build_stack
from tests.search_service.scripted_site import Script


@pytest.fixture
def vhost() -> Iterator[OwnVhost]:
    own = OwnVhost().create()
    yield own
    own.delete()


@pytest.fixture
def own_redis(tmp_path: Path) -> Iterator[OwnRedis]:
    own = OwnRedis(tmp_path).start()
    yield own
    own.stop()


@pytest.fixture
def own_postgres() -> Iterator[OwnPostgres]:
    own = OwnPostgres().init()
    upgrade(own.url)
    yield own
    own.destroy()


@pytest.fixture
def fault_stack(tmp_path: Path) -> Iterator[Callable[..., Stack]]:
    """``fault_stack(script, db_url=..., redis_url=..., broker_url=..., **search)``: the stack on the
    test's own servers, with the fast reconciler unless told otherwise."""
    with ExitStack() as exit_stack:

        def make(script: Script, **kwargs: Any) -> Stack:
            return build_stack(script, tmp_path, exit_stack, **{**FAST_RECONCILER, **kwargs})

        yield make
