"""RedisPageCache against the real Redis: first writer wins, scopes, TTL, and outages."""

from __future__ import annotations

import asyncio
import logging
import shutil
import socket
import subprocess
import time
from collections.abc import AsyncIterator

import pytest
from redis.asyncio import Redis

from common.cache import RedisPageCache

pytestmark = pytest.mark.anyio

URL = "http://localhost:7770/electronics.html"
PAGE_A = "Tab 0 (current): Electronics\n\n[1] RootWebArea 'Electronics' focused: True"
PAGE_B = "Tab 0 (current): Electronics\n\n[1] RootWebArea 'Electronics (other guess)' focused: True"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


async def stored_keys(client: Redis, namespace: str) -> list[str]:
    return [key async for key in client.scan_iter(f"{namespace}:*")]


async def test_first_writer_wins_among_concurrent_writers(redis_client: Redis, namespace: str) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm-7b", "job", "job-1", 3600)
    pages = [f"{PAGE_A}\n\t[{i}] StaticText 'writer {i}'" for i in range(8)]

    results = await asyncio.gather(*(cache.get_or_set(URL, page) for page in pages))

    used = {page for page, _ in results}
    assert len(used) == 1
    (winner,) = used
    assert winner in pages
    assert [hit for _, hit in results].count(False) == 1
    # the one miss is the writer whose page won
    assert next(page for page, hit in results if not hit) == winner
    assert (cache.hits, cache.misses) == (7, 1)
    assert await cache.get(URL) == winner


async def test_first_writer_wins_across_workers_with_their_own_connections(namespace: str) -> None:
    clients = [Redis(host="127.0.0.1", port=6379) for _ in range(4)]  # bytes replies, as a plain client
    try:
        caches = [RedisPageCache(c, namespace, "wm", "shared", None, 600) for c in clients]
        results = await asyncio.gather(
            *(cache.get_or_set(URL, f"{PAGE_A} worker {i}") for i, cache in enumerate(caches))
        )
        assert len({page for page, _ in results}) == 1
        assert all(isinstance(page, str) for page, _ in results)
        assert sum(cache.misses for cache in caches) == 1
        assert sum(cache.hits for cache in caches) == 3
    finally:
        for client in clients:
            async for key in client.scan_iter(f"{namespace}:*"):
                await client.delete(key)
            await client.aclose()


async def test_a_batch_keeps_its_order_in_one_round_trip_and_its_first_writer_wins(
    redis_client: Redis, namespace: str
) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm", "job", "job-1", 3600)
    other = "http://localhost:7770/cart.html"
    await cache.get_or_set(other, PAGE_B)
    calls: list[str] = []
    execute = redis_client.pipeline  # count the round trips: one pipeline for the whole batch

    def counting(*args, **kwargs):
        calls.append("pipeline")
        return execute(*args, **kwargs)

    redis_client.pipeline = counting  # type: ignore[method-assign]
    try:
        answers = await cache.get_or_set_many([(URL, PAGE_A), (other, PAGE_A), ("", PAGE_A), (URL, PAGE_B)])
    finally:
        redis_client.pipeline = execute  # type: ignore[method-assign]
    # a new URL, a stored one, one that cannot be a key, and the first item's URL again
    assert answers == [(PAGE_A, False), (PAGE_B, True), (PAGE_A, False), (PAGE_A, True)]
    assert calls == ["pipeline"] and (cache.hits, cache.misses) == (2, 3)
    assert await cache.get_many([URL, "http://localhost:7770/none.html", other]) == [PAGE_A, None, PAGE_B]
    assert (cache.hits, cache.misses) == (2, 3)  # lookups count nothing


async def test_urls_of_one_page_share_an_entry(redis_client: Redis, namespace: str) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm", "job", 7, 600)
    assert await cache.get_or_set("HTTP://LOCALHOST:7770/electronics.html/#top", PAGE_A) == (PAGE_A, False)
    assert await cache.get_or_set(URL, PAGE_B) == (PAGE_A, True)
    assert await cache.get_or_set(URL + "?page=2", PAGE_B) == (PAGE_B, False)
    assert len(await stored_keys(redis_client, namespace)) == 2


async def test_job_scope_isolates_jobs(redis_client: Redis, namespace: str) -> None:
    job1 = RedisPageCache(redis_client, namespace, "wm", "job", "job-1", 600)
    job2 = RedisPageCache(redis_client, namespace, "wm", "job", "job-2", 600)
    await job1.get_or_set(URL, PAGE_A)
    assert await job2.get_or_set(URL, PAGE_B) == (PAGE_B, False)
    assert await job1.get(URL) == PAGE_A
    assert await job2.get(URL) == PAGE_B


async def test_shared_scope_shares_across_jobs_but_not_across_world_models(
    redis_client: Redis, namespace: str
) -> None:
    job1 = RedisPageCache(redis_client, namespace, "wm", "shared", "job-1", 600)
    job2 = RedisPageCache(redis_client, namespace, "wm", "shared", "job-2", 600)
    other_model = RedisPageCache(redis_client, namespace, "wm-v2", "shared", "job-2", 600)
    await job1.get_or_set(URL, PAGE_A)
    assert await job2.get_or_set(URL, PAGE_B) == (PAGE_A, True)
    assert await other_model.get_or_set(URL, PAGE_B) == (PAGE_B, False)


async def test_key_names_the_world_model_and_job(redis_client: Redis, namespace: str) -> None:
    cache = RedisPageCache(redis_client, namespace, "Qwen/Qwen2.5-7B:wm", "job", "j:1", 600)
    await cache.get_or_set(URL, PAGE_A)
    (key,) = await stored_keys(redis_client, namespace)
    # separators inside the identity are escaped, so no two identities can build the same key
    assert key.startswith(f"{namespace}:page:Qwen%2FQwen2.5-7B%3Awm:job:j%3A1:")
    assert len(key.rsplit(":", 1)[1]) == 64


async def test_ttl_is_applied_on_first_write_and_not_extended_by_hits(
    redis_client: Redis, namespace: str
) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm", "job", 1, 120)
    await cache.get_or_set(URL, PAGE_A)
    (key,) = await stored_keys(redis_client, namespace)
    assert 0 < await redis_client.ttl(key) <= 120
    await redis_client.expire(key, 50)
    assert await cache.get_or_set(URL, PAGE_B) == (PAGE_A, True)
    assert 0 < await redis_client.ttl(key) <= 50


async def test_no_ttl_means_no_expiry(redis_client: Redis, namespace: str) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm", "job", 1, None)
    await cache.get_or_set(URL, PAGE_A)
    (key,) = await stored_keys(redis_client, namespace)
    assert await redis_client.ttl(key) == -1


async def test_get_is_a_lookup_that_leaves_the_counters_alone(redis_client: Redis, namespace: str) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm", "job", 1, 60)
    assert await cache.get(URL) is None
    await cache.get_or_set(URL, PAGE_A)
    assert await cache.get(URL) == PAGE_A
    assert (cache.hits, cache.misses) == (0, 1)


async def test_a_page_without_url_is_used_but_never_stored(redis_client: Redis, namespace: str) -> None:
    cache = RedisPageCache(redis_client, namespace, "wm", "job", 1, 60)
    assert await cache.get_or_set("", PAGE_A) == (PAGE_A, False)
    assert await cache.get_or_set("", PAGE_B) == (PAGE_B, False)
    assert await stored_keys(redis_client, namespace) == []
    assert cache.misses == 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"world_model_id": "", "scope": "job", "job_id": 1}, "world model"),
        ({"world_model_id": "wm", "scope": "job", "job_id": None}, "job id"),
        ({"world_model_id": "wm", "scope": "global", "job_id": 1}, "scope"),
        ({"world_model_id": "wm", "scope": "job", "job_id": 1, "ttl_s": 0}, "ttl_s"),
    ],
)
async def test_bad_configuration_is_rejected(redis_client: Redis, kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        RedisPageCache(redis_client, "ns", **kwargs)


async def test_closed_port_degrades_to_no_cache_with_one_warning(
    namespace: str, caplog: pytest.LogCaptureFixture
) -> None:
    client = Redis(host="127.0.0.1", port=free_port(), socket_connect_timeout=0.5, retry=None)
    cache = RedisPageCache(client, namespace, "wm", "job", 1, 60, op_timeout_s=1.0, retry_after_s=0.0)
    with caplog.at_level(logging.WARNING, logger="common.cache"):
        first = await cache.get_or_set(URL, PAGE_A)
        second = await cache.get_or_set(URL, PAGE_B)
        looked_up = await cache.get(URL)
        batch = await cache.get_or_set_many([(URL, PAGE_A), (URL, PAGE_B)])
    await client.aclose()
    assert first == (PAGE_A, False)
    assert second == (PAGE_B, False)  # no cache: each branch keeps its own page
    assert looked_up is None and batch == [(PAGE_A, False), (PAGE_B, False)]
    assert (cache.hits, cache.misses, cache.errors) == (0, 4, 4)
    warnings = [r for r in caplog.records if r.name == "common.cache" and r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "unreachable" in warnings[0].getMessage()


@pytest.fixture
async def silent_server() -> AsyncIterator[int]:
    """A TCP server that accepts connections and never answers: a Redis that hangs."""
    hold: list[asyncio.StreamWriter] = []

    async def accept(_reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        hold.append(writer)

    server = await asyncio.start_server(accept, "127.0.0.1", 0)
    yield server.sockets[0].getsockname()[1]
    for writer in hold:
        writer.close()
    server.close()
    await server.wait_closed()


async def test_a_hanging_redis_times_out_and_degrades(namespace: str, silent_server: int) -> None:
    client = Redis(host="127.0.0.1", port=silent_server, retry=None)
    cache = RedisPageCache(client, namespace, "wm", "job", 1, 60, op_timeout_s=0.2, retry_after_s=60.0)
    assert await cache.get_or_set(URL, PAGE_A) == (PAGE_A, False)
    # inside the retry window the cache does not wait on Redis again
    assert await cache.get_or_set(URL, PAGE_B) == (PAGE_B, False)
    assert cache.errors == 1
    assert cache.misses == 2
    await client.aclose()


@pytest.mark.skipif(shutil.which("redis-server") is None, reason="needs the redis-server binary")
async def test_the_cache_comes_back_when_redis_does(namespace: str, caplog: pytest.LogCaptureFixture) -> None:
    port = free_port()
    client = Redis(host="127.0.0.1", port=port, socket_connect_timeout=0.5, retry=None, decode_responses=True)
    cache = RedisPageCache(client, namespace, "wm", "job", 1, 60, op_timeout_s=1.0, retry_after_s=0.0)
    with caplog.at_level(logging.INFO, logger="common.cache"):
        assert await cache.get_or_set(URL, PAGE_A) == (PAGE_A, False)
        server = subprocess.Popen(
            ["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
            stdout=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 5
            while True:
                try:
                    await client.ping()
                    break
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    await asyncio.sleep(0.05)
            assert await cache.get_or_set(URL, PAGE_B) == (PAGE_B, False)
            assert await cache.get_or_set(URL, PAGE_A) == (PAGE_B, True)
        finally:
            await client.aclose()
            server.terminate()
            server.wait(timeout=5)
    assert any("reachable again" in r.getMessage() for r in caplog.records)
