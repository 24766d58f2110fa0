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
service. A model call that times out (``ModelTimeout``) fails the job at once, naming the role,
the limit and the settings that raise it: a rerun would send the same slow call again. A service
that refuses the worker's token fails the job at once, naming the setting.

The job's phase (``services.search.phases``) is on its row throughout: waiting for the services,
each stage of each batch (through the search's ``on_phase``), backing off before a rerun,
extracting; with the last model call's outcome. The worker logs one line per committed batch.
"""

from __future__ import annotations

import asyncio
import logging
import time
import traceback
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

from common.job_spec import InvalidSpec, JobSpec
from common.schemas import ReflectionRequest, ReflectionResponse
from common.settings import Settings
from services.search.environment import JobKit, ModelServiceDown, RunnerEnvironment
from services.search.jobs import BatchWrite, CallRecord, ClaimedJob, ClaimRefused, JobStatus, LeaseLost
from services.search.mcts import (
    BatchReport,
    MCTSConfig,
    ModelOutage,
    ModelRefused,
    ModelTimeout,
    SearchProgress,
    StopReason,
    TerminalReason,
    Tree,
    search,
)
from services.search.phases import Phase, PhaseBoard, iteration_line, row_writer
from services.search.spend import SpendRecorder
from services.search.trajectories import (
    ExtractionConfig,
    ExtractionResult,
    JudgeComparer,
    Reflector,
    extract,
    trajectory_rows,
)
from services.search.tree_cache import TreeBackedCache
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


async def run_job(
    job_id: str,
    env: RunnerEnvironment,
    *,
    worker_id: str = "local",
    message_id: str | None = None,
    infra_retry: bool = False,
) -> RunResult:
    """Run or resume ``job_id`` to its end. Never raises for a job's own problems: they are recorded.

    ``message_id`` is the broker message that delivered it (a stale copy is refused at the claim);
    while the job runs, a heartbeat tells the reconciler its worker is alive.
    """
    claim = env.lifecycle.claim(
        job_id, worker_id, env.settings.search.max_attempts, message_id=message_id, infra_retry=infra_retry
    )
    if isinstance(claim, ClaimRefused):
        log.info("job %s not run: %s", job_id, claim.reason)
        return RunResult(status=claim.status or "missing", notes=[claim.reason])
    if claim.resumed:
        log.info("job %s resumed at selection %d (delivery %d)", job_id, claim.iterations, claim.lease)
    result = RunResult(status=JobStatus.RUNNING.value)
    heartbeat = asyncio.create_task(_heartbeat(env, claim))
    board = PhaseBoard(row_writer(env.lifecycle.sessions, job_id, claim.lease))
    try:
        async with board:
            await _run_claimed(env, claim, board, result)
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
    finally:
        heartbeat.cancel()
    return result


async def _heartbeat(env: RunnerEnvironment, claim: ClaimedJob) -> None:
    """Beat every third of the lease (batch commits beat too); a failed beat is only logged: the
    next one, or the next commit, tells the reconciler the worker is alive."""
    interval = max(env.settings.search.lease_timeout_s / 3, 0.05)
    while True:
        await asyncio.sleep(interval)
        try:
            if not await asyncio.to_thread(env.lifecycle.heartbeat, claim.id, claim.lease):
                return  # the lease is gone or the job ended: the run's next write finds out
        except Exception:
            log.warning("job %s: heartbeat failed", claim.id, exc_info=True)


async def _run_claimed(
    env: RunnerEnvironment, claim: ClaimedJob, board: PhaseBoard, result: RunResult
) -> None:
    """The claimed job's search, extraction and end; failures are raised to ``run_job``."""
    job_id = claim.id
    spec = claim.spec
    tree = env.queries.search_tree(job_id, claim.objective)
    board.enter(Phase.WAITING, "for the model services' health checks")
    spend = SpendRecorder(env.lifecycle, job_id)
    try:
        async with env.open_kit(claim, board.waiting_for) as kit:
            await _search_and_finish(env, claim, spec, tree, kit, result, board, spend)
    finally:
        spend.close()


async def _search_and_finish(
    env: RunnerEnvironment,
    claim: ClaimedJob,
    spec: JobSpec,
    tree: Tree,
    kit: JobKit,
    result: RunResult,
    board: PhaseBoard,
    spend: SpendRecorder,
) -> None:
    """Each call is heard as it returns: by the phase board, and by the spend recorder."""
    job_id = claim.id

    def call_done(record: CallRecord) -> None:
        board.call_done(record)
        spend(record)

    kit.calls.on_call = call_done
    stop = await search_job(env, claim, spec, tree, kit, result, board, spend)
    trajectories = None
    if stop is not StopReason.CANCELLED and env.extract:
        board.enter(Phase.EXTRACTING, "valuable and rollback trajectories")
        trajectories, note = await extract_job(claim, spec, tree, kit, result, env.settings)
        result.notes.append(note)
    status = JobStatus.CANCELLED if stop is StopReason.CANCELLED else JobStatus.SUCCEEDED
    await board.flush()  # the finished job keeps the phase it ended in
    await asyncio.to_thread(spend.flush)  # every call's pending spend is written before it settles
    env.lifecycle.finish(
        job_id,
        claim.lease,
        status,
        stop.value,
        trajectories=trajectories,
        calls=kit.calls.drain(),
        notes=result.notes,
    )
    result.status, result.stop_reason = status.value, stop.value


async def search_job(
    env: RunnerEnvironment,
    claim: ClaimedJob,
    spec: JobSpec,
    tree: Tree,
    kit: JobKit,
    result: RunResult,
    board: PhaseBoard | None = None,
    spend: SpendRecorder | None = None,
) -> StopReason:
    """``mcts.search`` from the stored tree, each batch committed; an outage waits and searches on."""
    board = board or PhaseBoard(lambda _: None)
    progress = _progress(claim, tree)
    retries = env.settings.search.outage_retries
    # the tree backs the URL cache: a page Redis lost is taken from the tree (services.search.tree_cache)
    cache = TreeBackedCache(kit.cache, tree) if kit.cache is not None else None
    started, wait_at_start = time.perf_counter(), kit.calls.wait_s
    try:
        async with Committer(env, claim, tree, progress, kit, result, board, spend) as commit:
            for rerun in range(retries + 1):
                try:
                    config = MCTSConfig.of(spec)
                    task = (claim.objective, claim.start_observation, claim.start_url)
                    found = await search(
                        *task,
                        kit.models,
                        config,
                        cache,
                        tree=tree,
                        progress=progress,
                        on_batch=commit,
                        on_phase=board.on_phase,
                    )
                    return found.stop_reason
                except ModelTimeout as timeout:
                    raise JobFailed(timeout_message(timeout, env)) from timeout
                except ModelOutage as outage:
                    if rerun == retries:
                        raise JobFailed(f"{outage}; gave up after {rerun} reruns") from outage
                    log.warning("job %s: %s; rerun %d of %d", claim.id, outage, rerun + 1, retries)
                    pause = env.settings.search.outage_backoff_s * 2**rerun
                    until = datetime.now(UTC) + timedelta(seconds=pause)
                    board.enter(
                        Phase.BACKING_OFF,
                        f"rerun {rerun + 1} of {retries} at {until:%H:%M:%S} UTC after: {outage}",
                        rerun=rerun + 1,
                        of=retries,
                        until=until.isoformat(),
                    )
                    await asyncio.sleep(pause)
                    service = outage.role.replace("_", " ")
                    board.enter(Phase.WAITING, f"for the {service} service (rerun {rerun + 1} of {retries})")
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
        board: PhaseBoard | None = None,
        spend: SpendRecorder | None = None,
    ) -> None:
        self.env, self.claim, self.tree, self.progress, self.kit, self.result = (
            env, claim, tree, progress, kit, result
        )  # fmt: skip
        self.board, self.spend = board, spend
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
        p = self.progress
        last_call = self.board.state.get("last_call") if self.board else None
        budget = self.claim.spec.iterations
        log.info(iteration_line(self.claim.id, p.iterations, budget, p.nodes, p.best_value,
                                p.total_tokens, last_call))  # fmt: skip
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
            if self.spend is not None:  # the batch's calls are pending before the commit settles them
                self.spend.flush()
            return self.env.lifecycle.save_batch(self.claim.id, self.claim.lease, write)
        finally:
            self.result.db_write_s += time.perf_counter() - started


class RetryingReflector:
    """Reflections wait and retry like the search's calls: a reward judge that is down or
    restarting for a moment costs the job time, not trajectories (``search.outage_retries``
    reruns after ``search.outage_backoff_s``, doubling)."""

    def __init__(self, inner: Reflector, retries: int, backoff_s: float) -> None:
        self.inner, self.retries, self.backoff_s = inner, retries, backoff_s
        self.retried = 0

    async def reflect(self, req: ReflectionRequest) -> ReflectionResponse:
        for attempt in range(self.retries + 1):
            try:
                return await self.inner.reflect(req)
            except Exception:
                if attempt == self.retries:
                    raise
                self.retried += 1
                await asyncio.sleep(self.backoff_s * 2**attempt)
        raise AssertionError("unreachable")  # the last attempt returns or raises


async def extract_job(
    claim: ClaimedJob, spec: JobSpec, tree: Tree, kit: JobKit, result: RunResult, settings: Settings
) -> tuple[list[dict], str]:
    """Valuable and rollback trajectories as the job stores them (one chat per step), and the
    job's note on what extraction did.

    Reflections wait and retry like search calls; those that still fail leave their rollback
    trajectories out and the job says so in its notes with the count: never a silent shortfall.
    """
    started = time.perf_counter()
    search = settings.search
    reflector = RetryingReflector(kit.reflector, search.outage_retries, search.outage_backoff_s)
    judge = None
    if spec.comparer == "judge":
        if kit.compare is None:
            raise JobFailed("the job asks for comparer judge, but this worker has no reward judge to ask")
        judge = JudgeComparer(kit.compare, tree.objective, spec.seed)
    extracted = await extract(
        tree, ExtractionConfig.of(spec), reflector, comparer=judge, proposer=kit.models.proposer
    )
    errors = [*extracted.errors, *(judge.errors if judge else [])]
    for error in errors:
        log.warning("job %s: %s", claim.id, error)
    if extracted.errors:
        result.notes.append(
            f"extraction incomplete: {len(extracted.errors)} rollback reflections failed after "
            f"{settings.search.outage_retries} retries each, their rollback trajectories are missing "
            f"(first: {extracted.errors[0]})"
        )
    result.extraction_s = time.perf_counter() - started
    return trajectory_rows(tree.objective, extracted.trajectories), extraction_note(
        extracted, spec, judge, len(errors)
    )


def extraction_note(
    extracted: ExtractionResult, spec: JobSpec, judge: JudgeComparer | None, errors: int
) -> str:
    """What extraction did, for the job's notes: merges, closing steps, unfinished trajectories."""
    how = f"the reward judge ({judge.calls} compare calls)" if judge else "the text heuristic"
    unfinished = sum(1 for t in extracted.valuable if not t.finished)
    note = (
        f"extraction: pruning merged {extracted.merges} nodes ({how}); {len(extracted.valuable)} valuable "
        f"trajectories at value >= {spec.trajectory_threshold} ({extracted.closed} given the policy's "
        f"closing stop, {unfinished} unfinished: left out of exports by default), "
        f"{len(extracted.rollback)} rollback"
    )
    return note + (f"; {errors} extraction calls failed (see the worker log)" if errors else "")


def timeout_message(timeout: ModelTimeout, env: RunnerEnvironment) -> str:
    """The failure of a job whose model call timed out: the role, the limit and how to raise it."""
    role = ROLES[timeout.role if timeout.role in ROLES else "reward"]
    setting = f"WEBSYNTH_{role.name.upper()}__LLM__TIMEOUT_S"
    return (
        f"{timeout}. To give the {role.label} longer: submit the job with {role.name}_timeout_s "
        f"(the worker's wait per call), or raise {setting} on the worker (its default wait) and on "
        f"the {role.label} service (its wait on the model server); or make the call shorter "
        f"({role.name}_max_tokens{', policy_samples' if role.name == 'policy' else ''})"
    )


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
