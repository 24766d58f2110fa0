"""The URL cache loses its keys (Redis restarted without persistence, or down): the tree answers.

On the test's own Redis: a job run by a worker process through a restart mid-job, and the cache
itself. Without the tree behind it the cache hands a second, different page out
for a URL the job's tree already holds (the control below shows it); with ``TreeBackedCache`` the
tree's page is used, counted a hit, and written back to Redis.
"""

from __future__ import annotations

import asyncio
from collections import defaultdict
from collections.abc import Callable

from redis.asyncio import Redis

from common.cache import RedisPageCache
from services.search.mcts import Tree
from services.search.tree_cache import TreeBackedCache
from tests.faults.infra import OwnRedis
from tests.search_service.harness import Stack
from tests.search_service.scripted_site import OBJECTIVE, Script, Site

ROOT_URL, PRODUCT_URL, ORDERS_URL = "http://shop/", "http://shop/product/33", "http://shop/orders"
ROOT_PAGE, PRODUCT_PAGE = "[1] RootWebArea 'Dashboard'", "[1] RootWebArea 'Product 33'"
OTHER_PAGE = "[1] RootWebArea 'Product 33, imagined again'"


NODE_FIELDS = ("id", "parent_id", "action", "url", "observation", "value", "visits", "terminal_reason")


def _nodes(stack: Stack, job_id: str) -> list[dict]:
    return stack.api.get(f"/v1/jobs/{job_id}/tree").json()["nodes"]


def test_a_redis_restart_mid_job_keeps_one_page_per_url_and_the_same_tree(
    fault_stack: Callable[..., Stack], own_redis: OwnRedis, site: Site
) -> None:
    body = dict(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page)
    body.update(iterations=12, seed=5, parallel=1)
    # the world model imagines every page anew at each call: only the cache keeps a URL's page
    clean = fault_stack(Script(site, vary_pages=True), redis_url=own_redis.url)
    clean.start_worker()
    job = clean.submit(**body)
    assert clean.wait(job["id"], timeout=120)["status"] == "succeeded"
    expected = [tuple(n[f] for f in NODE_FIELDS) for n in _nodes(clean, job["id"])]

    faulty = fault_stack(Script(site, vary_pages=True, delay_s={"world_model": 0.1}), redis_url=own_redis.url)
    faulty.start_worker()
    job = faulty.submit(**body)
    faulty.wait(job["id"], until=lambda j: j["progress"]["iterations"] >= 4, timeout=60)
    own_redis.stop()
    own_redis.start()  # no persistence: every key of the job is gone
    done = faulty.wait(job["id"], timeout=120)
    assert done["status"] == "succeeded" and done["progress"]["iterations"] == 12

    nodes = _nodes(faulty, job["id"])
    pages: dict[str, set[str]] = defaultdict(set)
    for n in nodes:
        if n["page_cache"] is not None:  # pages that went through the cache (not changed in place)
            pages[n["url"]].add(n["observation"])
    assert pages and all(len(seen) == 1 for seen in pages.values()), pages
    assert [tuple(n[f] for f in NODE_FIELDS) for n in nodes] == expected  # the same-seed tree


def tree_with_product_page() -> Tree:
    tree = Tree.new("objective", ROOT_PAGE, ROOT_URL)
    tree.add_child(0, action="click [5]", observation=PRODUCT_PAGE, url=PRODUCT_URL, page_cache="miss")
    # a page changed in place (same URL as its parent) never went through the cache: not indexed
    tree.add_child(0, action="click [6]", observation="[1] RootWebArea 'menu open'", url=ROOT_URL)
    return tree


def test_a_restarted_redis_loses_the_page_and_the_tree_gives_it_back(own_redis: OwnRedis) -> None:
    async def run() -> None:
        client = Redis.from_url(own_redis.url)
        redis_cache = RedisPageCache(client, world_model_id="wm", job_id="j1")
        tree = tree_with_product_page()
        await redis_cache.get_or_set_many([(ROOT_URL, ROOT_PAGE), (PRODUCT_URL, PRODUCT_PAGE)])
        await client.aclose()
        own_redis.stop()
        own_redis.start()  # no persistence: every key is gone
        client = Redis.from_url(own_redis.url)
        redis_cache = RedisPageCache(client, world_model_id="wm", job_id="j1")
        try:
            # Control: Redis alone now takes a second page for the URL, as if it were new.
            assert await redis_cache.get_many([PRODUCT_URL]) == [None]
            cache = TreeBackedCache(redis_cache, tree)
            assert await cache.get_or_set_many([(PRODUCT_URL, OTHER_PAGE), (ORDERS_URL, "[1] orders")]) == [
                (PRODUCT_PAGE, True),
                ("[1] orders", False),
            ]
            assert await redis_cache.get_many([PRODUCT_URL, ORDERS_URL]) == [PRODUCT_PAGE, "[1] orders"]
            assert await cache.get_many([ROOT_URL, "http://shop/product/33/"]) == [ROOT_PAGE, PRODUCT_PAGE]
            assert cache.refills >= 1
        finally:
            await client.aclose()

    asyncio.run(run())


def test_with_redis_down_the_tree_and_the_batch_still_keep_one_page_per_url(own_redis: OwnRedis) -> None:
    async def run() -> None:
        client = Redis.from_url(own_redis.url)
        redis_cache = RedisPageCache(client, world_model_id="wm", job_id="j2", op_timeout_s=0.5)
        own_redis.stop()
        cache = TreeBackedCache(redis_cache, tree_with_product_page())
        try:
            answers = await cache.get_or_set_many(
                [
                    (PRODUCT_URL, OTHER_PAGE),
                    (ORDERS_URL, "[1] orders A"),
                    (ORDERS_URL + "#top", "[1] orders B"),
                ]
            )
            assert answers == [(PRODUCT_PAGE, True), ("[1] orders A", False), ("[1] orders A", True)]
            assert await cache.get_many([PRODUCT_URL, ORDERS_URL]) == [PRODUCT_PAGE, None]
        finally:
            await client.aclose()

    asyncio.run(run())
