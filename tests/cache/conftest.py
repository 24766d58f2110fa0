"""The real Redis at 127.0.0.1:6379, with a namespace no other test (or engineer) uses."""

from __future__ import annotations

import uuid
from collections.abc import AsyncIterator

import pytest
from redis.asyncio import Redis

REDIS_URL = "redis://127.0.0.1:6379/0"


@pytest.fixture
def namespace() -> str:
    return f"websynth_test_{uuid.uuid4().hex}"


@pytest.fixture
async def redis_client(namespace: str) -> AsyncIterator[Redis]:
    client = Redis.from_url(REDIS_URL, decode_responses=True)
    yield client
    keys = [key async for key in client.scan_iter(f"{namespace}:*")]
    if keys:
        await client.delete(*keys)
    await client.aclose()


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"
