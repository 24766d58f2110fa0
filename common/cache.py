"""The world model's URL page cache: the first page generated for a URL is the page of that URL.

Paper, section 3.2: "a hash table that uses the URL as the key to store previously generated page
states", so every branch of the search that reaches one URL sees one page. Here the table is
Redis (``SET NX``: the first writer wins, also between workers), or a dict for the embedded demo.

A key is ``<namespace>:page:<world model id>:<job:<id> | shared>:<sha256 of the normalised URL>``.
The world model's identity is part of it because two models predict different pages for one URL;
the job is part of it unless the scope is ``shared``, where every job of that world model reuses
the pages of the others. Entries expire ``ttl_s`` after their first write (a hit does not extend
them), so a shared cache does not pin stale predictions forever.

The cache must never fail a search: when Redis is unreachable or slow, ``RedisPageCache`` logs one
warning, answers as if it had no cache (the page given is the page used, counted as a miss) and
tries Redis again after ``retry_after_s``.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import time
from collections.abc import Callable, MutableMapping, Sequence
from typing import Literal
from urllib.parse import parse_qsl, quote, urlencode, urlsplit, urlunsplit

from redis import exceptions as redis_errors
from redis.asyncio import Redis

from common.actions import Action, ActionType

log = logging.getLogger(__name__)

Scope = Literal["job", "shared"]
_DEFAULT_PORTS = {"http": 80, "https": 443}
_OUTAGE_ERRORS = (redis_errors.ConnectionError, redis_errors.TimeoutError, OSError, TimeoutError)


def known_next_url(action: Action, url_history: Sequence[str]) -> tuple[str, str] | None:
    """``(url, source)`` of the page ``action`` leads to when no model is needed to know it:
    ``goto [url]`` goes to its URL (``goto``), ``go_back`` to the last earlier URL (``history``).

    The world model states these URLs the same way, so a search can look the page up before it
    asks the model at all.
    """
    if action.type is ActionType.GOTO and action.text:
        return action.text, "goto"
    if action.type is ActionType.GO_BACK and url_history:
        return url_history[-1], "history"
    return None


class InvalidURLError(ValueError):
    """A URL that cannot be a cache key (empty, or with a malformed port)."""


def normalise_url(url: str) -> str:
    """The form of ``url`` that the cache keys on; two URLs of one page give one form.

    Rules, in order: surrounding whitespace is dropped; the scheme and host are lowercased
    (userinfo, path and query keep their case, servers may treat them case-sensitively); the
    default port of the scheme (http 80, https 443) is dropped; the fragment is dropped (it never
    reaches the server); query parameters are sorted by name then value and re-encoded, so
    ``a b``, ``a+b`` and ``a%20b`` agree and a bare ``?flag`` becomes ``?flag=``; a trailing slash
    of the path is dropped except for the root, and a URL with a host and no path gets ``/``.
    Raises ``InvalidURLError`` for an empty URL or a non-numeric port.
    """
    text = url.strip()
    if not text:
        raise InvalidURLError("an empty URL cannot be a cache key")
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    netloc = parts.netloc
    if netloc:
        try:
            port = parts.port
        except ValueError as exc:
            raise InvalidURLError(f"bad port in {url!r}: {exc}") from exc
        host = (parts.hostname or "").lower()
        if ":" in host:
            host = f"[{host}]"
        userinfo = netloc.rpartition("@")[0]
        netloc = f"{userinfo}@{host}" if userinfo else host
        if port is not None and _DEFAULT_PORTS.get(scheme) != port:
            netloc = f"{netloc}:{port}"
    path = parts.path
    if len(path) > 1:
        path = path.rstrip("/") or "/"
    if netloc and not path:
        path = "/"
    query = urlencode(sorted(parse_qsl(parts.query, keep_blank_values=True)), quote_via=quote)
    return urlunsplit((scheme, netloc, path, query, ""))


class _PageKeys:
    """Validated cache identity, the key of each URL, and the hit/miss counters."""

    def __init__(
        self, namespace: str, world_model_id: str, scope: Scope, job_id: str | int | None, ttl_s: int | None
    ) -> None:
        if not namespace:
            raise ValueError("the cache needs a namespace")
        if not world_model_id:
            raise ValueError("the cache needs the world model's identity: pages differ between models")
        if scope not in ("job", "shared"):
            raise ValueError(f"cache scope must be 'job' or 'shared', got {scope!r}")
        if scope == "job" and (job_id is None or str(job_id) == ""):
            raise ValueError("a job-scoped cache needs the job id")
        if ttl_s is not None and ttl_s <= 0:
            raise ValueError(f"ttl_s must be positive (or None for no expiry), got {ttl_s}")
        scope_part = f"job:{quote(str(job_id), safe='')}" if scope == "job" else "shared"
        self.prefix = f"{namespace}:page:{quote(world_model_id, safe='')}:{scope_part}:"
        self.scope = scope
        self.ttl_s = ttl_s
        self.hits = 0
        self.misses = 0

    def key(self, url: str) -> str | None:
        """The key of ``url``, or None when the URL cannot be one (such a page is never shared)."""
        try:
            normalised = normalise_url(url)
        except InvalidURLError:
            return None
        return self.prefix + hashlib.sha256(normalised.encode()).hexdigest()

    def count(self, hit: bool) -> None:
        if hit:
            self.hits += 1
        else:
            self.misses += 1


class RedisPageCache(_PageKeys):
    """The page cache in Redis, shared by every worker; ``hits``/``misses`` count ``get_or_set``."""

    def __init__(
        self,
        redis_client: Redis,
        namespace: str = "websynth",
        world_model_id: str = "",
        scope: Scope = "job",
        job_id: str | int | None = None,
        ttl_s: int | None = None,
        *,
        op_timeout_s: float = 2.0,
        retry_after_s: float = 30.0,
    ) -> None:
        super().__init__(namespace, world_model_id, scope, job_id, ttl_s)
        self.redis = redis_client
        self.op_timeout_s = op_timeout_s
        self.retry_after_s = retry_after_s
        self.errors = 0  # operations answered without Redis because it was unreachable
        self._down_until: float | None = None

    def _available(self) -> bool:
        return self._down_until is None or time.monotonic() >= self._down_until

    def _outage(self, exc: BaseException) -> None:
        self.errors += 1
        if self._down_until is None:
            detail = str(exc) or f"no answer within {self.op_timeout_s}s"
            log.warning(
                "page cache: Redis unreachable (%s: %s); continuing without the cache, retrying in %.0fs",
                type(exc).__name__, detail, self.retry_after_s,
            )  # fmt: skip
        self._down_until = time.monotonic() + self.retry_after_s

    def _recovered(self) -> None:
        if self._down_until is not None:
            log.info("page cache: Redis reachable again")
            self._down_until = None

    async def get_or_set(self, url: str, page: str) -> tuple[str, bool]:
        """``(page to use, hit)``: the stored page of ``url``, or ``page`` after storing it."""
        return (await self.get_or_set_many([(url, page)]))[0]

    async def get_or_set_many(self, items: Sequence[tuple[str, str]]) -> list[tuple[str, bool]]:
        """``get_or_set`` of each ``(url, page)`` in order, in one round trip to Redis.

        One transaction: each SET NX either stores its page or leaves the first writer's, and the
        GET after it returns whichever is there now, so no expiry can slip in between; an earlier
        item of the same URL is the first writer of a later one.
        """
        keys = [self.key(url) for url, _ in items]
        answers = [(page, False) for _, page in items]
        todo = [i for i, key in enumerate(keys) if key is not None]
        if todo and self._available():
            try:
                async with asyncio.timeout(self.op_timeout_s), self.redis.pipeline(transaction=True) as pipe:
                    for i in todo:
                        pipe.set(keys[i], items[i][1], nx=True, ex=self.ttl_s)
                        pipe.get(keys[i])
                    replies = await pipe.execute()
            except _OUTAGE_ERRORS as exc:
                self._outage(exc)
            else:
                self._recovered()
                for n, i in enumerate(todo):
                    stored, current = replies[2 * n], replies[2 * n + 1]
                    if not stored and current is not None:
                        answers[i] = (_text(current), True)
        for _, hit in answers:
            self.count(hit)
        return answers

    async def get(self, url: str) -> str | None:
        """The stored page of ``url`` or None; a lookup only, so the counters do not change."""
        return (await self.get_many([url]))[0]

    async def get_many(self, urls: Sequence[str]) -> list[str | None]:
        """``get`` of each URL, in one round trip to Redis."""
        keys = [self.key(url) for url in urls]
        todo = [i for i, key in enumerate(keys) if key is not None]
        found: list[str | None] = [None] * len(urls)
        if not todo or not self._available():
            return found
        try:
            async with asyncio.timeout(self.op_timeout_s):
                values = await self.redis.mget([keys[i] for i in todo])
        except _OUTAGE_ERRORS as exc:
            self._outage(exc)
            return found
        self._recovered()
        for i, value in zip(todo, values, strict=True):
            found[i] = None if value is None else _text(value)
        return found


def _text(value: str | bytes) -> str:
    return value.decode() if isinstance(value, bytes) else value


class MemoryPageCache(_PageKeys):
    """The same cache in a dict, for the embedded demo; pass one ``store`` to several jobs to share.

    ``clock`` is the time source of the TTL (seconds, monotonic).
    """

    def __init__(
        self,
        namespace: str = "websynth",
        world_model_id: str = "",
        scope: Scope = "job",
        job_id: str | int | None = None,
        ttl_s: int | None = None,
        *,
        store: MutableMapping[str, tuple[str, float | None]] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(namespace, world_model_id, scope, job_id, ttl_s)
        self.store: MutableMapping[str, tuple[str, float | None]] = {} if store is None else store
        self.clock = clock

    def _lookup(self, key: str) -> str | None:
        entry = self.store.get(key)
        if entry is None:
            return None
        page, expires_at = entry
        if expires_at is not None and self.clock() >= expires_at:
            del self.store[key]
            return None
        return page

    async def get_or_set(self, url: str, page: str) -> tuple[str, bool]:
        """``(page to use, hit)``, as ``RedisPageCache.get_or_set``."""
        key = self.key(url)
        if key is None:
            self.count(False)
            return page, False
        current = self._lookup(key)
        if current is not None:
            self.count(True)
            return current, True
        expires_at = None if self.ttl_s is None else self.clock() + self.ttl_s
        self.store[key] = (page, expires_at)
        self.count(False)
        return page, False

    async def get_or_set_many(self, items: Sequence[tuple[str, str]]) -> list[tuple[str, bool]]:
        return [await self.get_or_set(url, page) for url, page in items]

    async def get(self, url: str) -> str | None:
        key = self.key(url)
        return None if key is None else self._lookup(key)

    async def get_many(self, urls: Sequence[str]) -> list[str | None]:
        return [await self.get(url) for url in urls]
