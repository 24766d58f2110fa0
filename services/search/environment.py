"""What a job runs against: the job tables, the three model services, the page cache.

The worker's environment reaches the services over HTTP with the page cache in Redis
(``job_environment``); the demo uses the same with the cache in memory (``memory_page_cache``) and
SQLite; tests may put the role objects in process (``local_environment``). ``run_job`` cannot tell
them apart.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from dataclasses import dataclass
from typing import Any

from redis.asyncio import Redis
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from common.cache import MemoryPageCache, RedisPageCache
from common.db import make_engine, session_factory
from common.settings import Settings
from services.client import InProcessClient, ServiceClient, ServiceError
from services.search.adapters import CallLog, Client, ServiceReflector, service_models
from services.search.jobs import ClaimedJob, JobLifecycle, JobQueries
from services.search.mcts import Models, PageCache
from services.search.trajectories import Reflector
from services.verbs import ROLES

log = logging.getLogger(__name__)

# where the job spec's url_first (null) is on: backends that continue a reply cheaply (prefix caching)
URL_FIRST_BACKENDS = frozenset({"openai", "vllm"})


@dataclass
class JobKit:
    """What one job runs against, opened for the duration of the job."""

    models: Models
    cache: PageCache | None
    calls: CallLog  # every model call of the job, drained into the job's rows at each commit
    reflector: Reflector  # writes rollback reflections (the reward judge)
    ready: Callable[[], Awaitable[None]]  # waits until the model services answer again


OpenKit = Callable[[ClaimedJob], AbstractAsyncContextManager[JobKit]]
PageCacheOpener = Callable[[Settings, ClaimedJob, str], AbstractAsyncContextManager[PageCache | None]]
Clients = Callable[[Settings], dict[str, Any]]


@dataclass
class RunnerEnvironment:
    lifecycle: JobLifecycle
    queries: JobQueries
    settings: Settings
    open_kit: OpenKit
    extract: bool = True  # False: the tree only, no trajectories (the overhead benchmarks)


class ModelServiceDown(RuntimeError):
    """A model service that does not answer its health check when a job starts."""


def service_clients(settings: Settings) -> dict[str, Any]:
    """The three model services' clients, as their settings sections say."""
    return {
        role: ServiceClient(section.client_url(), section.auth_token, timeout=section.llm.timeout_s)
        for role in ROLES
        for section in (getattr(settings, role),)
    }


def job_environment(
    settings: Settings,
    sessions: sessionmaker[Session] | None = None,
    *,
    clients: Clients = service_clients,
    open_cache: PageCacheOpener | None = None,
) -> RunnerEnvironment:
    """Jobs over ``sessions`` (default: the settings' database), the clients ``clients`` builds and
    the page cache ``open_cache`` opens (default: Redis)."""
    opener = open_cache or redis_page_cache

    @asynccontextmanager
    async def open_kit(claim: ClaimedJob) -> AsyncIterator[JobKit]:
        by_role: dict[str, Client] = clients(settings)
        calls = CallLog()
        try:
            await require_services(by_role, settings)
            backend, identity = await world_model_identity(by_role["world_model"], settings)
            spec = claim.spec
            url_first = spec.url_first if spec.url_first is not None else backend in URL_FIRST_BACKENDS
            async with opener(settings, claim, identity) as cache:
                yield JobKit(
                    models=service_models(by_role, calls, url_first=url_first),
                    cache=cache,
                    calls=calls,
                    reflector=ServiceReflector(by_role["reward"], calls),
                    ready=lambda: require_services(by_role, settings),
                )
        finally:
            for client in by_role.values():
                await client.aclose()

    sessions = sessions or process_sessions(settings.database_url)
    return RunnerEnvironment(JobLifecycle(sessions), JobQueries(sessions), settings, open_kit)


def local_environment(
    settings: Settings, sessions: sessionmaker[Session], *, policy: Any, world_model: Any, reward: Any
) -> RunnerEnvironment:
    """The role objects in process instead of HTTP services, the page cache in memory."""
    roles = {"policy": policy, "world_model": world_model, "reward": reward}
    return job_environment(
        settings,
        sessions,
        clients=lambda _: {role: InProcessClient(obj) for role, obj in roles.items()},
        open_cache=memory_page_cache,
    )


# --- the model services ---------------------------------------------------------------------------


async def _service_problems(clients: dict[str, Any], settings: Settings) -> list[str]:
    checks = await asyncio.gather(*(c.health() for c in clients.values()), return_exceptions=True)
    problems = []
    for role, outcome in zip(clients, checks, strict=True):
        if isinstance(outcome, ServiceError):
            url = getattr(settings, role).client_url()
            problems.append(
                f"the {ROLES[role].label} service at {url} does not answer ({outcome}): start it with "
                f"`websynth serve {ROLES[role].command}`, "
                f"or set WEBSYNTH_{role.upper()}__URL to where it runs"
            )
        elif isinstance(outcome, BaseException):
            raise outcome
    return problems


async def require_services(clients: dict[str, Any], settings: Settings) -> None:
    """Wait up to ``search.service_wait_s`` for the model services, then fail the job naming them.

    Without this, a job whose world model (say) is down would wait out its outage reruns on the
    first batch; failing at once is not right either on a cluster: a vLLM restart would let the
    workers drain the whole queue into failed jobs. So a worker holds its one job (prefetch 1: the
    rest stay queued) and re-checks with backoff until the services answer or the wait is over.
    """
    deadline = time.monotonic() + settings.search.service_wait_s
    delay = 1.0
    while problems := await _service_problems(clients, settings):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise ModelServiceDown("; ".join(problems))
        log.warning("waiting up to %.0f s for model services: %s", remaining, "; ".join(problems))
        await asyncio.sleep(min(delay, remaining))
        delay = min(delay * 2, 30.0)


async def world_model_identity(client: Any, settings: Settings) -> tuple[str, str]:
    """The world model service's backend, and the identity the URL cache keys on: what the
    service says it serves (``backend/model``)."""
    try:
        health = await client.health()
        backend, model = str(health.get("backend", "")), str(health.get("model", ""))
    except Exception:
        backend, model = settings.world_model.llm.backend, settings.world_model.llm.model
    return backend, f"{backend}/{model}"


# --- the page cache -------------------------------------------------------------------------------


@asynccontextmanager
async def redis_page_cache(
    settings: Settings, claim: ClaimedJob, world_model_id: str
) -> AsyncIterator[PageCache]:
    """The production page cache: Redis, one connection per job."""
    redis = Redis.from_url(settings.redis_url)
    try:
        yield RedisPageCache(
            redis,
            namespace=settings.search.cache_namespace,
            world_model_id=world_model_id,
            scope=settings.search.cache_scope,
            job_id=claim.id,
            ttl_s=settings.search.cache_ttl_s,
        )
    finally:
        await redis.aclose()


@asynccontextmanager
async def memory_page_cache(
    settings: Settings, claim: ClaimedJob, world_model_id: str
) -> AsyncIterator[PageCache]:
    """The embedded default: the page cache in this process's memory instead of Redis."""
    yield MemoryPageCache(world_model_id=world_model_id, scope="job", job_id=claim.id)


# --- database engines -----------------------------------------------------------------------------

_engines: dict[str, Engine] = {}


def reset_process_state() -> None:
    """Forget engines inherited over ``fork``; each process opens its own connections."""
    for engine in _engines.values():
        engine.dispose(close=False)
    _engines.clear()


def process_sessions(url: str) -> sessionmaker[Session]:
    """One engine per database URL per process (a worker runs many jobs over one pool)."""
    if url not in _engines:
        _engines[url] = make_engine(url)
    return session_factory(_engines[url])
