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
from common.job_spec import JobSpec
from common.schemas import CompareRequest, CompareResponse
from common.settings import Settings
from services.client import InProcessClient, ServiceClient, ServiceError
from services.search.adapters import CallLog, Client, ServiceComparer, ServiceReflector, service_models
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
    # asks the reward judge whether two sibling actions are redundant (pruning, comparer: judge)
    compare: Callable[[CompareRequest], Awaitable[CompareResponse]] | None = None


# open_kit(claim, on_wait): on_wait(why) hears what the job waits for (the services that do not
# answer yet), for the job's phase
OnWait = Callable[[str], None]
OpenKit = Callable[[ClaimedJob, OnWait | None], AbstractAsyncContextManager[JobKit]]
PageCacheOpener = Callable[[Settings, ClaimedJob, str], AbstractAsyncContextManager[PageCache | None]]
Clients = Callable[[Settings, JobSpec], dict[str, Any]]


@dataclass
class RunnerEnvironment:
    lifecycle: JobLifecycle
    queries: JobQueries
    settings: Settings
    open_kit: OpenKit
    extract: bool = True  # False: the tree only, no trajectories (the overhead benchmarks)


class ModelServiceDown(RuntimeError):
    """A model service that does not answer its health check when a job starts."""


def service_clients(settings: Settings, spec: JobSpec | None = None) -> dict[str, Any]:
    """The three model services' clients, as their settings sections say; a call's time limit is
    the job's (``spec.<role>_timeout_s``) where it sets one, else the role's ``LLM__TIMEOUT_S``."""
    spec = spec or JobSpec()
    return {
        role: ServiceClient(
            section.client_url(), section.auth_token, timeout=spec.timeout_for(role) or section.llm.timeout_s
        )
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
    async def open_kit(claim: ClaimedJob, on_wait: OnWait | None = None) -> AsyncIterator[JobKit]:
        spec = claim.spec
        by_role: dict[str, Client] = clients(settings, spec)
        calls = CallLog()
        try:
            await require_services(by_role, settings, on_wait)
            backend, identity = await world_model_identity(by_role["world_model"], settings)
            url_first = spec.url_first if spec.url_first is not None else backend in URL_FIRST_BACKENDS
            async with opener(settings, claim, identity) as cache:
                yield JobKit(
                    models=service_models(by_role, calls, url_first=url_first, spec=spec),
                    cache=cache,
                    calls=calls,
                    reflector=ServiceReflector(by_role["reward"], calls, spec),
                    ready=lambda: require_services(by_role, settings, on_wait),
                    compare=ServiceComparer(by_role["reward"], calls).compare,
                )
        finally:
            for client in by_role.values():
                await client.aclose()

    sessions = sessions or process_sessions(settings.database_url, settings.search.lease_timeout_s)
    return RunnerEnvironment(JobLifecycle(sessions), JobQueries(sessions), settings, open_kit)


def local_environment(
    settings: Settings, sessions: sessionmaker[Session], *, policy: Any, world_model: Any, reward: Any
) -> RunnerEnvironment:
    """The role objects in process instead of HTTP services, the page cache in memory."""
    roles = {"policy": policy, "world_model": world_model, "reward": reward}
    return job_environment(
        settings,
        sessions,
        clients=lambda *_: {role: InProcessClient(obj) for role, obj in roles.items()},
        open_cache=memory_page_cache,
    )


# --- the model services ---------------------------------------------------------------------------


async def _service_problems(clients: dict[str, Any], settings: Settings) -> list[str]:
    checks = await asyncio.gather(*(c.health() for c in clients.values()), return_exceptions=True)
    problems = []
    for role, outcome in zip(clients, checks, strict=True):
        if isinstance(outcome, ServiceError) and outcome.kind == "not_ready":
            problems.append(
                f"{outcome.detail}; start its model server (vLLM, `websynth serve openai`), or set "
                f"WEBSYNTH_{role.upper()}__LLM__BASE_URL on that service to where it runs"
            )
        elif isinstance(outcome, ServiceError):
            url = getattr(settings, role).client_url()
            problems.append(
                f"the {ROLES[role].label} service at {url} does not answer ({outcome}): start it with "
                f"`websynth serve {ROLES[role].command}`, "
                f"or set WEBSYNTH_{role.upper()}__URL to where it runs"
            )
        elif isinstance(outcome, BaseException):
            raise outcome
    return problems


async def require_services(
    clients: dict[str, Any], settings: Settings, on_wait: OnWait | None = None
) -> None:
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
        if on_wait is not None:
            on_wait(f"up to {remaining:.0f} s more for: {'; '.join(problems)}")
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


def process_sessions(url: str, idle_transaction_s: float | None = None) -> sessionmaker[Session]:
    """One engine per database URL per process (a worker runs many jobs over one pool).

    On Postgres, ``idle_transaction_s`` ends a transaction left open that long
    (``idle_in_transaction_session_timeout``): a worker frozen or partitioned mid-commit must not
    hold its job's row lock past its lease, or the reconciler could never re-send the job.
    """
    if url not in _engines:
        kwargs: dict[str, Any] = {}
        if idle_transaction_s and url.startswith("postgresql"):
            timeout_ms = int(idle_transaction_s * 1000)
            kwargs["connect_args"] = {"options": f"-c idle_in_transaction_session_timeout={timeout_ms}"}
        _engines[url] = make_engine(url, **kwargs)
    return session_factory(_engines[url])
