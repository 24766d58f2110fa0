"""MemoryPageCache: the demo's cache keeps RedisPageCache's behaviour without a server."""

from __future__ import annotations

import asyncio

import pytest

from common.cache import MemoryPageCache

pytestmark = pytest.mark.anyio

URL = "http://localhost:7770/electronics.html"


class FakeClock:
    """A clock the test moves by hand, so TTLs expire without sleeping."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


async def test_first_writer_wins_and_counts() -> None:
    cache = MemoryPageCache(world_model_id="wm", job_id=1)
    results = await asyncio.gather(*(cache.get_or_set(URL, f"page {i}") for i in range(5)))
    assert results == [("page 0", False)] + [("page 0", True)] * 4
    assert (cache.hits, cache.misses) == (4, 1)
    assert await cache.get("http://LOCALHOST:7770/electronics.html#x") == "page 0"


async def test_entries_expire_after_ttl_from_the_first_write() -> None:
    clock = FakeClock()
    cache = MemoryPageCache(world_model_id="wm", job_id=1, ttl_s=10, clock=clock)
    await cache.get_or_set(URL, "first")
    clock.now += 9
    assert await cache.get_or_set(URL, "second") == ("first", True)
    clock.now += 1
    assert await cache.get(URL) is None
    assert await cache.get_or_set(URL, "third") == ("third", False)


async def test_scopes_over_one_store() -> None:
    store: dict = {}
    job1 = MemoryPageCache(world_model_id="wm", scope="job", job_id=1, store=store)
    job2 = MemoryPageCache(world_model_id="wm", scope="job", job_id=2, store=store)
    shared1 = MemoryPageCache(world_model_id="wm", scope="shared", job_id=1, store=store)
    shared2 = MemoryPageCache(world_model_id="wm", scope="shared", job_id=2, store=store)
    await job1.get_or_set(URL, "job1 page")
    assert await job2.get_or_set(URL, "job2 page") == ("job2 page", False)
    await shared1.get_or_set(URL, "shared page")
    assert await shared2.get_or_set(URL, "other") == ("shared page", True)
    assert len(store) == 3


async def test_a_page_without_url_is_not_stored() -> None:
    cache = MemoryPageCache(world_model_id="wm", job_id=1)
    assert await cache.get_or_set(" ", "a") == ("a", False)
    assert await cache.get_or_set(" ", "b") == ("b", False)
    assert cache.store == {}


def test_same_validation_as_the_redis_cache() -> None:
    with pytest.raises(ValueError, match="job id"):
        MemoryPageCache(world_model_id="wm", scope="job")
