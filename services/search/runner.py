"""Runs one job: claim it, search (committing each batch), extract trajectories, finish.

The runner does not need Celery: the worker calls ``run_job`` inside its task, the demo calls it
directly. Resuming is the normal path, not a special case: every run loads whatever tree the
database holds (just the root on a first run) and continues at the job's selection count, whose
generators (``services.seeds``) make the continuation identical to an uninterrupted run.

Each batch is committed in a thread while the next batch's model calls are in flight (double
buffering: the commit costs the loop only the snapshot of its rows and a read of the cancel flag);
commits stay in order, at most one is pending, and the search's end waits for the last.

A model service that is unavailable mid-job (``ModelOutage``) leaves the batch it hit unapplied;
the runner waits (``search.outage_backoff_s``, doubling, then the services' health) and searches
on from the same tree, up to ``search.outage_retries`` times, then fails the job naming the
service. A service that refuses the worker's token fails the job at once, naming the setting.
"""

from __future__ import annotations

import asyncio
import logging
import time
import traceback
from dataclasses import dataclass, field

from common.job_spec import InvalidSpec, JobSpec
from services.search.environment import JobKit, ModelServiceDown, RunnerEnvironment
from services.search.jobs import BatchWrite, ClaimedJob, ClaimRefused, JobStatus, LeaseLost
from services.search.mcts import (
    BatchReport,
    MCTSConfig,
    ModelOutage,
    ModelRefused,
    SearchProgress,
    StopReason,
    TerminalReason,
    Tree,
    search,
)
from services.search.trajectories import ExtractionConfig, extract, trajectory_rows
from services.verbs import ROLES

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """How one delivery of a job ended, with its timings (what the overhead benchmarks read)."""

    status: str
    stop_reason: str | None = None
    iterations_run: int = 0  # selections committed by this delivery
    batches: int = 0
    expanded_nodes: int = 0  # selections whose node got children (not unexpandable)
    new_nodes: int = 0
    wall_s: float = 0.0  # the search, database writes included
    model_wait_s: float = 0.0  # the part of wall_s with at least one model call in flight
    db_write_s: float = 0.0  # time the commits took (in a thread, beside the next batch's calls)
    db_wait_s: float = 0.0  # the part of wall_s the loop waited for the database
    extraction_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def engine_s(self) -> float:
        return self.wall_s - self.model_wait_s


class JobFailed(RuntimeError):
    """The job cannot go on, for a reason its message names (a setting, a service)."""


async def run_job(job_id: str, env: RunnerEnvironment, *, worker_id: str = "local") -> RunResult:
    """Run or resume ``job_id`` to its end. Never raises for a job's own problems: they are recorded."""
    claim = env.lifecycle.claim(job_id, worker_id, env.settings.search.max_attempts)
    if isinstance(claim, ClaimRefused):
        log.info("job %s not run: %s", job_id, claim.reason)
        return RunResult(status=claim.status or "missing", notes=[claim.reason])
    if claim.resumed:
        log.info("job %s resumed at selection %d (delivery %d)", job_id, claim.iterations, claim.lease)
    result = RunResult(status=JobStatus.RUNNING.value)
    try:
        spec = claim.spec
        tree = env.queries.search_tree(job_id, claim.objective)
        async with env.open_kit(claim) as kit:
            stop = await search_job(env, claim, spec, tree, kit, result)
            trajectories = None
            if stop is not StopReason.CANCELLED and env.extract:
                trajectories = await extract_job(claim, spec, tree, kit, result)
            status = JobStatus.CANCELLED if stop is StopReason.CANCELLED else JobStatus.SUCCEEDED
            env.lifecycle.finish(
                job_id, claim.lease, status, stop.value, trajectories=trajectories, calls=kit.calls.drain()
            )
        result.status, result.stop_reason = status.value, stop.value
    except LeaseLost as exc:
        log.warning("%s; this delivery stops without writing", exc)
        result.status = "lease_lost"
    except (JobFailed, ModelServiceDown, InvalidSpec) as exc:  # the message says what to fix
        log.error("job %s failed: %s", job_id, exc)
        _record_failure(env, job_id, claim.lease, str(exc), result)
    except Exception as exc:
        log.exception("job %s failed", job_id)
        _record_failure(
            env, job_id, claim.lease, "".join(traceback.format_exception_only(exc)).strip(), result
        )
    return result


async def search_job(
    env: RunnerEnvironment, claim: ClaimedJob, spec: JobSpec, tree: Tree, kit: JobKit, result: RunResult
) -> StopReason:
    """``mcts.search`` from the stored tree, each batch committed; an outage waits and searches on."""
    progress = _progress(claim, tree)
    retries = env.settings.search.outage_retries
    started, wait_at_start = time.perf_counter(), kit.calls.wait_s
    try:
        async with Committer(env, claim, tree, progress, kit, result) as commit:
            for rerun in range(retries + 1):
                try:
                    config = MCTSConfig.of(spec)
                    task = (claim.objective, claim.start_observation, claim.start_url)
                    found = await search(
                        *task, kit.models, config, kit.cache, tree=tree, progress=progress, on_batch=commit
                    )
                    return found.stop_reason
                except ModelOutage as outage:
                    if rerun == retries:
                        raise JobFailed(f"{outage}; gave up after {rerun} reruns") from outage
                    log.warning("job %s: %s; rerun %d of %d", claim.id, outage, rerun + 1, retries)
                    await asyncio.sleep(env.settings.search.outage_backoff_s * 2**rerun)
                    await kit.ready()
                except ModelRefused as refused:
                    raise JobFailed(refused_message(refused, env)) from refused
        raise AssertionError("unreachable")  # the last rerun returns or raises
    finally:
        result.wall_s = time.perf_counter() - started
        result.model_wait_s = kit.calls.wait_s - wait_at_start


class Committer:
    """The search's ``on_batch``: each batch's transaction in a thread, in order, at most one
    pending (see the module docstring); the cancel flag is read at once, so a cancel still stops
    the search after the batch in flight. A commit that fails (``LeaseLost``, the database) is
    raised by the next batch or at the end, before anything later is written."""

    def __init__(
        self,
        env: RunnerEnvironment,
        claim: ClaimedJob,
        tree: Tree,
        progress: SearchProgress,
        kit: JobKit,
        result: RunResult,
    ) -> None:
        self.env, self.claim, self.tree, self.progress, self.kit, self.result = (
            env, claim, tree, progress, kit, result
        )  # fmt: skip
        self.pending: asyncio.Task[bool] | None = None
        self._watch = env.queries.cancel_watch(claim.id)

    async def __aenter__(self) -> Committer:
        self.cancel_requested = self._watch.__enter__()
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.wait()
        finally:
            self._watch.__exit__(None, None, None)

    async def __call__(self, report: BatchReport) -> bool:
        """Commit ``report``; whether to go on (no cancel requested)."""
        tree, result = self.tree, self.result
        write = BatchWrite(
            report, len(tree), tree.best_value(), self.progress.elapsed_s, self.kit.calls.drain()
        )
        result.batches += 1
        result.iterations_run += len(report.selected)
        result.expanded_nodes += report.expanded
        result.new_nodes += len(report.new_nodes)
        await self.wait()
        waited = time.perf_counter()
        cancel_requested = self.cancel_requested()
        result.db_wait_s += time.perf_counter() - waited
        self.pending = asyncio.create_task(asyncio.to_thread(self._save, write))
        return not cancel_requested

    async def wait(self) -> None:
        if self.pending is not None:
            pending, self.pending = self.pending, None
            waited = time.perf_counter()
            try:
                await pending
            finally:
                self.result.db_wait_s += time.perf_counter() - waited

    def _save(self, write: BatchWrite) -> bool:
        started = time.perf_counter()
        try:
            return self.env.lifecycle.save_batch(self.claim.id, self.claim.lease, write)
        finally:
            self.result.db_write_s += time.perf_counter() - started


async def extract_job(
    claim: ClaimedJob, spec: JobSpec, tree: Tree, kit: JobKit, result: RunResult
) -> list[dict]:
    """Valuable and rollback trajectories as the job stores them: one chat per step."""
    started = time.perf_counter()
    extracted = await extract(tree, ExtractionConfig.of(spec), kit.reflector)
    for error in extracted.errors:
        log.warning("job %s: %s", claim.id, error)
    result.extraction_s = time.perf_counter() - started
    return trajectory_rows(tree.objective, extracted.trajectories)


def refused_message(refused: ModelRefused, env: RunnerEnvironment) -> str:
    """The failure of a job whose calls a service refused for the worker's token."""
    role = ROLES[refused.role]
    url = getattr(env.settings, role.name).client_url()
    return (
        f"the {role.label} service at {url} refused the token ({refused.detail}): "
        f"set WEBSYNTH_{role.name.upper()}__AUTH_TOKEN on the worker to that service's token"
    )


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
        cache_saved=claim.cache_saved,
    )


def _record_failure(env: RunnerEnvironment, job_id: str, lease: int, error: str, result: RunResult) -> None:
    try:
        env.lifecycle.fail(job_id, lease, error)
    except LeaseLost:
        result.status = "lease_lost"
    else:
        result.status = JobStatus.FAILED.value
    result.notes.append(error)
