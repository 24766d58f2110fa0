"""The URL cache loses its keys (Redis restarted without persistence, or down): the tree answers.

On the test's own Redis. Without the tree behind it the cache hands a second, different page out
for a URL the job's tree already holds (the control below shows it); with ``TreeBackedCache`` the
tree's page is used, counted a hit, and written back to Redis.
"""

from __future__ import annotations

import asyncio

from redis.asyncio import Redis

from common.cache import RedisPageCache
from services.search.mcts import Tree
from services.search.tree_cache import TreeBackedCache
from tests.faults.infra import OwnRedis

ROOT_URL, PRODUCT_URL, ORDERS_URL = "http://shop/", "http://shop/product/33", "http://shop/orders"
ROOT_PAGE, PRODUCT_PAGE = "[1] RootWebArea 'Dashboard'", "[1] RootWebArea 'Product 33'"
OTHER_PAGE = "[1] RootWebArea 'Product 33, imagined again'"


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
