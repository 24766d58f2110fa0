"""Runs one job: claim it, rebuild its tree, iterate WebMCTS until a budget or a cancel, extract trajectories.

The runner is the only place where the pure search meets the outside world (models, cache,
database), and it does not need Celery: the worker calls ``run_job`` inside its task, the embedded
demo calls it directly with SQLite, in-process roles and an in-memory cache
(``local_environment``).

Resuming is the normal path, not a special case: every run loads whatever tree the database holds
(just the root on a first run) and continues at the job's iteration counter, whose generator
``Random(f"{seed}:{iteration}")`` makes the continuation identical to an uninterrupted run.
"""

from __future__ import annotations

import asyncio
import logging
import time
import traceback
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from redis.asyncio import Redis
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from common.cache import MemoryPageCache, RedisPageCache
from common.db import make_engine, session_factory
from common.job_spec import InvalidSpec
from common.settings import Settings
from services.client import InProcessClient, ServiceClient, ServiceError
from services.search.adapters import CallLog, ServiceReflector, service_models
from services.search.jobs import (
    ClaimedJob,
    ClaimRefused,
    IterationWrite,
    JobLifecycle,
    JobQueries,
    JobStatus,
    LeaseLost,
)
from services.search.mcts import (
    MCTSConfig,
    Models,
    PageCache,
    SearchProgress,
    StopReason,
    TerminalReason,
    Tree,
    check_budget,
    record,
    run_iteration,
)
from services.search.trajectories import ExtractionConfig, Reflector, extract, trajectory_rows
from services.verbs import ROLES

log = logging.getLogger(__name__)


@dataclass
class JobKit:
    """What one job runs against, opened for the duration of the job."""

    models: Models
    cache: PageCache | None
    reflector: Reflector | None = None  # writes rollback reflections; None: valuable only
    ready: Callable[[], Awaitable[None]] | None = None  # waits until the model services answer


Extract = Callable[[Tree, ClaimedJob, JobKit], Awaitable[list[dict[str, Any]]]]
OpenKit = Callable[[ClaimedJob, CallLog], AbstractAsyncContextManager[JobKit]]


@dataclass
class RunnerEnvironment:
    """The database, the model/cache factory and the trajectory extractor a runner uses."""

    lifecycle: JobLifecycle
    queries: JobQueries
    settings: Settings
    open_kit: OpenKit
    extract: Extract | None = None  # None: no trajectories (the tree is still stored)


@dataclass
class RunResult:
    """How one delivery of a job ended, with its timings (what the overhead benchmark reads)."""

    status: str
    stop_reason: str | None = None
    iterations_run: int = 0
    expanded_nodes: int = 0  # iterations whose selected node got children (not unexpandable)
    new_nodes: int = 0
    wall_s: float = 0.0  # the search loop, database writes included
    model_wait_s: float = 0.0  # the part of wall_s spent waiting for model calls
    db_write_s: float = 0.0  # the part of wall_s spent committing iterations
    extraction_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def engine_s(self) -> float:
        return self.wall_s - self.model_wait_s


def _progress(claim: ClaimedJob, tree: Tree) -> SearchProgress:
    return SearchProgress(
        iterations=claim.iterations,
        nodes=len(tree),
        usage=claim.usage,
        elapsed_s=claim.search_time_s,
        goals=sum(1 for n in tree if n.terminal_reason == TerminalReason.GOAL),
        best_value=tree.best_value(),
        cache_hits=claim.cache_hits,
        cache_misses=claim.cache_misses,
    )


async def run_job(job_id: str, env: RunnerEnvironment, *, worker_id: str = "local") -> RunResult:
    """Run or resume ``job_id`` to its end. Never raises for a job's own problems: they are recorded."""
    claim = env.lifecycle.claim(job_id, worker_id, env.settings.search.max_attempts)
    if isinstance(claim, ClaimRefused):
        log.info("job %s not run: %s", job_id, claim.reason)
        return RunResult(status=claim.status or "missing", notes=[claim.reason])
    if claim.resumed:
        log.info("job %s resumed at iteration %d (delivery %d)", job_id, claim.iterations, claim.lease)
    result = RunResult(status=JobStatus.RUNNING.value)
    calls = CallLog()
    try:
        tree = env.queries.search_tree(job_id, claim.objective)
        config = MCTSConfig.of(claim.spec)
        async with env.open_kit(claim, calls) as kit:
            stop = await _search(env, claim, tree, config, kit, calls, result)
            trajectories = None
            if stop != StopReason.CANCELLED and env.extract is not None:
                started = time.perf_counter()
                trajectories = await env.extract(tree, claim, kit)
                result.extraction_s = time.perf_counter() - started
        status = JobStatus.CANCELLED if stop == StopReason.CANCELLED else JobStatus.SUCCEEDED
        env.lifecycle.finish(
            job_id, claim.lease, status, stop.value, trajectories=trajectories, calls=calls.drain()
        )
        result.status, result.stop_reason = status.value, stop.value
    except LeaseLost as exc:
        log.warning("%s; this delivery stops without writing", exc)
        result.status = "lease_lost"
    except (ModelServiceDown, ModelServiceRefused, InvalidSpec) as exc:  # the message says what to fix
        log.error("job %s failed: %s", job_id, exc)
        _record_failure(env, job_id, claim.lease, str(exc), result)
    except Exception as exc:
        log.exception("job %s failed", job_id)
        error = "".join(traceback.format_exception_only(exc)).strip()
        _record_failure(env, job_id, claim.lease, error, result)
    return result


def _record_failure(env: RunnerEnvironment, job_id: str, lease: int, error: str, result: RunResult) -> None:
    try:
        env.lifecycle.fail(job_id, lease, error)
    except LeaseLost:
        result.status = "lease_lost"
    else:
        result.status = JobStatus.FAILED.value
    result.notes.append(error)


async def _search(
    env: RunnerEnvironment,
    claim: ClaimedJob,
    tree: Tree,
    config: MCTSConfig,
    kit: JobKit,
    calls: CallLog,
    result: RunResult,
) -> StopReason:
    """The loop: one committed iteration at a time until the first stop reason."""
    progress = _progress(claim, tree)
    started = time.perf_counter()
    wait_at_start = calls.wait_s
    settings = env.settings
    cancel_requested = env.queries.cancel_requested(claim.id)
    reruns = 0  # of the current iteration, after a model service was unavailable
    try:
        while True:
            progress.elapsed_s = claim.search_time_s + (time.perf_counter() - started)
            if cancel_requested:
                return StopReason.CANCELLED
            stop = check_budget(progress, config)
            if stop is not None:
                return stop
            report = await run_iteration(tree, config, kit.models, kit.cache, progress.iterations)
            if (refused := refused_token(calls, settings)) is not None:
                raise refused
            outage, calls.unavailable = calls.unavailable, None
            if outage is not None and reruns < settings.search.outage_retries:
                # A restarting service is not the model failing: forget this iteration (its calls
                # stay logged), wait, and run it again with the same generator.
                reruns += 1
                log.warning(
                    "job %s iteration %d: the %s service was unavailable (%s); rerun %d of %d",
                    claim.id,
                    report.iteration,
                    outage[0],
                    outage[1],
                    reruns,
                    settings.search.outage_retries,
                )
                tree.nodes = env.queries.search_tree(claim.id, claim.objective).nodes
                await asyncio.sleep(settings.search.outage_backoff_s * 2 ** (reruns - 1))
                if kit.ready is not None:
                    await kit.ready()
                continue
            reruns = 0
            if report.selected is None:
                return report.stop or StopReason.EXHAUSTED
            record(progress, report, tree)
            write_started = time.perf_counter()
            cancel_requested = env.lifecycle.save_iteration(
                claim.id,
                claim.lease,
                IterationWrite(
                    report=report,
                    node_count=len(tree),
                    best_value=tree.best_value(),
                    search_time_s=claim.search_time_s + (time.perf_counter() - started),
                    calls=calls.drain(),
                ),
            )
            result.db_write_s += time.perf_counter() - write_started
            result.iterations_run += 1
            result.expanded_nodes += bool(report.new_nodes)
            result.new_nodes += len(report.new_nodes)
    finally:
        result.wall_s = time.perf_counter() - started
        result.model_wait_s = calls.wait_s - wait_at_start


# --- environments ---------------------------------------------------------------------------------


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


def service_client(section: Any) -> ServiceClient:
    """The client of one model service, as its settings section (``settings.policy``, ...) says."""
    return ServiceClient(section.client_url(), section.auth_token, timeout=section.llm.timeout_s)


class ModelServiceDown(RuntimeError):
    """A model service that does not answer its health check when a job starts."""


class ModelServiceRefused(RuntimeError):
    """A model service that refused the worker's bearer token: every further call would be refused too."""


def refused_token(calls: CallLog, settings: Settings) -> ModelServiceRefused | None:
    """The error that fails the job when a call of this iteration was refused for its token."""
    if calls.refused is None:
        return None
    role, exc = calls.refused
    section = "reward" if role == "reflection" else role  # the reward service writes reflections
    url = getattr(settings, section).client_url()
    return ModelServiceRefused(
        f"the {section.replace('_', ' ')} service at {url} refused the token ({exc.detail}): "
        f"set WEBSYNTH_{section.upper()}__AUTH_TOKEN on the worker to that service's token"
    )


async def _service_problems(clients: dict[str, Any], settings: Settings) -> list[str]:
    checks = await asyncio.gather(*(c.health() for c in clients.values()), return_exceptions=True)
    problems = []
    for role, outcome in zip(clients, checks, strict=True):
        if isinstance(outcome, ServiceError):
            url = getattr(settings, role).client_url()
            name = role.replace("_", " ")
            problems.append(
                f"the {name} service at {url} does not answer ({outcome}): start it with "
                f"`websynth serve {ROLES[role].command}`, "
                f"or set WEBSYNTH_{role.upper()}__URL to where it runs"
            )
        elif isinstance(outcome, BaseException):
            raise outcome
    return problems


async def require_services(clients: dict[str, Any], settings: Settings) -> None:
    """Wait up to ``search.service_wait_s`` for the model services, then fail the job naming them.

    Without this, a job whose world model (say) is down still "succeeds": every child is recorded
    as failed and the search stops with an exhausted tree and no trajectories, which reads as a
    bad task rather than a missing service. Failing at once is not right either on a cluster: a
    vLLM restart would let the workers drain the whole queue into failed jobs. So a worker holds
    its one job (prefetch 1: the rest stay queued) and re-checks with backoff until the services
    answer or the wait is over.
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


async def world_model_identity(client: Any, settings: Settings) -> str:
    """The identity the URL cache keys on: what the world model service says it serves."""
    try:
        health = await client.health()
        return f"{health.get('backend', '')}/{health.get('model', '')}"
    except Exception:
        llm = settings.world_model.llm
        return f"{llm.backend}/{llm.model}"


PageCacheOpener = Callable[[Settings, ClaimedJob, str], AbstractAsyncContextManager[PageCache | None]]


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


def http_environment(
    settings: Settings,
    sessions: sessionmaker[Session] | None = None,
    *,
    open_cache: PageCacheOpener = redis_page_cache,
) -> RunnerEnvironment:
    """The model services over HTTP; the page cache in Redis unless ``open_cache`` says otherwise.

    The embedded demo passes an opener of an in-memory cache and its SQLite sessions.
    """

    @asynccontextmanager
    async def open_kit(claim: ClaimedJob, calls: CallLog) -> AsyncIterator[JobKit]:
        s = settings
        clients = {role: service_client(getattr(s, role)) for role in ROLES}
        try:
            await require_services(clients, s)
            async with open_cache(s, claim, await world_model_identity(clients["world_model"], s)) as cache:
                yield JobKit(
                    models=service_models(clients, calls, claim.spec.k),
                    cache=cache,
                    reflector=ServiceReflector(clients["reward"], calls),
                    ready=lambda: require_services(clients, s),
                )
        finally:
            for client in clients.values():
                await client.aclose()

    return RunnerEnvironment(
        **_stores(sessions or process_sessions(settings.database_url)),
        settings=settings,
        open_kit=open_kit,
        extract=default_extractor(),
    )


def worker_environment(settings: Settings) -> RunnerEnvironment:
    return http_environment(settings)


def local_environment(
    settings: Settings,
    sessions: sessionmaker[Session],
    *,
    policy: Any,
    world_model: Any,
    reward: Any,
    cache_factory: Callable[[ClaimedJob], PageCache | None] | None = None,
) -> RunnerEnvironment:
    """In-process roles instead of HTTP services (the embedded demo), any cache (e.g. MemoryPageCache)."""

    @asynccontextmanager
    async def open_kit(claim: ClaimedJob, calls: CallLog) -> AsyncIterator[JobKit]:
        clients = {
            "policy": InProcessClient(policy),
            "world_model": InProcessClient(world_model),
            "reward": InProcessClient(reward),
        }
        yield JobKit(
            models=service_models(clients, calls, claim.spec.k),
            cache=cache_factory(claim) if cache_factory else None,
            reflector=ServiceReflector(clients["reward"], calls),
        )

    return RunnerEnvironment(
        **_stores(sessions), settings=settings, open_kit=open_kit, extract=default_extractor()
    )


async def extract_trajectories(tree: Tree, claim: ClaimedJob, kit: JobKit) -> list[dict[str, Any]]:
    """Valuable and rollback trajectories as the job stores them: one chat per step."""
    result = await extract(tree, ExtractionConfig.of(claim.spec), kit.reflector)
    for error in result.errors:
        log.warning("job %s: %s", claim.id, error)
    return trajectory_rows(tree.objective, result.trajectories)


def _stores(sessions: sessionmaker[Session]) -> dict[str, Any]:
    return {"lifecycle": JobLifecycle(sessions), "queries": JobQueries(sessions)}


def default_extractor() -> Extract:
    return extract_trajectories
