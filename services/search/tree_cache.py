"""The URL cache backed by the job's own tree: same URL, same page, even when Redis loses its keys.

Redis is the fast path and the place jobs of a shared scope meet, but not the truth: a restart
without persistence, an eviction or an outage empties it while a job runs, and the next branch
that reaches a URL the tree already holds would get a second, different page for it. The tree
(in Postgres, loaded into the worker) is the truth, so ``TreeBackedCache`` answers from it first:

- a URL some node of the tree already has a page for (the root, or a node whose page went through
  the cache: ``page_cache`` hit or miss) gets that page, the first one in node order, and the page
  is written back to Redis (``SET NX``) so other readers see it again;
- any other URL goes to Redis as before, once per URL of the batch: later items of the URL take
  the first one's page (what ``SET NX`` does), also while Redis is down.

It keeps ``services.search.mcts`` pure: the search sees one more ``PageCache``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from common.cache import normalise_url
from services.search.mcts import PageCache, Tree

log = logging.getLogger(__name__)


def _key(url: str) -> str | None:
    try:
        return normalise_url(url)
    except ValueError:
        return None


class TreeBackedCache:
    """``inner`` (Redis) in front, ``tree`` behind it (see the module docstring)."""

    def __init__(self, inner: PageCache | None, tree: Tree) -> None:
        self.inner = inner
        self.tree = tree
        self._pages: dict[str, str] = {}
        self._indexed = -1  # the highest node id indexed so far (ids are sequential)
        self.refills = 0  # pages the tree gave back to the cache

    def _index(self) -> dict[str, str]:
        for node_id in sorted(i for i in self.tree.nodes if i > self._indexed):
            node = self.tree.nodes[node_id]
            self._indexed = node_id
            if node.url and (node.parent_id is None or node.page_cache in ("hit", "miss")):
                key = _key(node.url)
                if key is not None:
                    self._pages.setdefault(key, node.observation)
        return self._pages

    def _from_tree(self, urls: Sequence[str]) -> list[str | None]:
        pages = self._index()
        return [pages.get(k) if (k := _key(url)) is not None else None for url in urls]

    async def _refill(self, items: list[tuple[str, str]]) -> None:
        if self.inner is None or not items:
            return
        try:
            await self.inner.get_or_set_many(items)
            self.refills += len(items)
        except Exception:  # a cache that fails is no cache; the tree still answers
            log.debug("could not refill the page cache", exc_info=True)

    async def get_many(self, urls: Sequence[str]) -> list[str | None]:
        found: list[str | None] = [None] * len(urls)
        if self.inner is not None:
            try:
                found = list(await self.inner.get_many(urls))
            except Exception:
                log.debug("page cache lookup failed; the tree answers", exc_info=True)
        from_tree = self._from_tree(urls)
        lost = [
            (url, page) for url, page, got in zip(urls, from_tree, found, strict=True) if page and not got
        ]
        await self._refill(lost)
        # the tree wins where both answer: it is what this job's other branches saw
        return [tree_page or got for tree_page, got in zip(from_tree, found, strict=True)]

    async def get_or_set_many(self, items: Sequence[tuple[str, str]]) -> list[tuple[str, bool]]:
        from_tree = self._from_tree([url for url, _ in items])
        answers: list[tuple[str, bool] | None] = [(page, True) if page else None for page in from_tree]
        await self._refill([(url, page) for (url, _), page in zip(items, from_tree, strict=True) if page])
        rest = [i for i, a in enumerate(answers) if a is None]
        # One item per URL goes to Redis; later items of that URL take its answer, as SET NX
        # would, also when Redis is down and answers every item as new.
        first: dict[str, int] = {}
        for i in rest:
            first.setdefault(_key(items[i][0]) or items[i][0], i)
        asked = [items[i] for i in first.values()]
        got: list[tuple[str, bool]] | None = None
        if asked and self.inner is not None:
            try:
                got = list(await self.inner.get_or_set_many(asked))
            except Exception:
                log.debug("page cache write failed; the batch's first page per URL is used", exc_info=True)
        if got is None or len(got) != len(asked):
            got = [(page, False) for _, page in asked]
        by_key = dict(zip(first, got, strict=True))
        for i in rest:
            key = _key(items[i][0]) or items[i][0]
            page, hit = by_key[key]
            answers[i] = (page, hit) if first[key] == i else (page, True)
        return [a for a in answers if a is not None]
