"""Every write of a job's status, and the tree writes that go with it: claim, commit, finish, cancel.

Two guarantees make a redelivered job safe:

- **One transaction per commit.** A commit's new nodes, its updated ancestors, its model calls and
  the job's counters are written together, so a worker killed mid-search leaves the tree exactly as
  it was after the previous commit; the resumed job re-runs the lost work with the same seeded
  generators (``services.seeds``) and produces the same nodes.
- **A lease, fenced on every write.** Each delivery that claims the job increments
  ``jobs.attempts`` and writes only ``WHERE attempts = <its claim>``. A worker that was presumed
  dead but is still running (a network partition, a broker timeout) finds its lease gone at its
  next commit and stops, instead of writing a second copy of the tree. ``UNIQUE(job_id,
  node_index)`` backs this up at the database level.

On Postgres a search commit does not wait for its WAL flush (``synchronous_commit = off`` for that
transaction only): a database crash may lose the last few commits, never part of one, and the
resumed job re-runs them exactly as after a worker crash. The job's final commit (status,
trajectories) is durable as usual. The API's writes (cancel, a job the broker refused) take the
row lock instead of a lease: they happen outside any delivery.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import bindparam, case, delete, insert, select, text, update
from sqlalchemy.orm import Session, sessionmaker

from common.db import transaction
from common.db.base import utcnow
from common.job_spec import JobSpec, stored_spec
from common.schemas import Usage
from services.search.jobs.tables import (
    UPDATED_NODE_FIELDS,
    CallOutcome,
    Job,
    JobStatus,
    ModelCall,
    Node,
    Trajectory,
    node_row,
)
from services.search.mcts import BatchReport, Tree
from services.search.mcts import Node as TreeNode

log = logging.getLogger(__name__)


class LeaseLost(RuntimeError):
    """Another delivery of this job has claimed it since; this worker must stop writing."""


@dataclass
class CallRecord:
    """One model call as the accounting table stores it."""

    role: str
    outcome: CallOutcome = CallOutcome.OK
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    error: str | None = None
    phase: str | None = None  # world model: full, url or page (see services.search.mcts.pages)
    node: int | None = None  # the node whose expansion the call served
    action: str | None = None  # world model, reward: the candidate it predicted or scored


def attribute_calls(calls: list[CallRecord], new_nodes: list[TreeNode]) -> list[int | None]:
    """The node each call concerns (``model_calls.node_index``), for the inspector's per-node cost.

    The policy's call belongs to the node it expanded; a world-model or reward call to the child
    made from its candidate (a node's candidates are distinct canonical actions, so the pair names
    the child). A call whose child is not among ``new_nodes`` (an expansion an outage stopped, and
    that was rerun with other candidates) stays the job's alone (None).
    """
    children = {(n.parent_id, n.action): n.id for n in new_nodes}
    return [c.node if c.node is None or c.action is None else children.get((c.node, c.action)) for c in calls]


@dataclass
class ClaimedJob:
    """What a worker needs to run a job it has just claimed."""

    id: str
    lease: int
    objective: str
    start_url: str
    start_observation: str
    settings: dict[str, Any]
    iterations: int
    search_time_s: float
    usage: Usage
    cache_hits: int
    cache_misses: int
    cache_saved: int
    resumed: bool

    @property
    def spec(self) -> JobSpec:
        """The job's knobs as stored; ``InvalidSpec`` when the row does not validate."""
        return stored_spec(self.settings)


@dataclass
class ClaimRefused:
    """The delivery must not run the job; ``status`` is the job's status afterwards (None: no such job)."""

    status: str | None
    reason: str


@dataclass
class BatchWrite:
    """One batch to commit. The nodes' rows are taken when it is made: the search goes on changing
    the tree while the commit runs (``services.search.runner``)."""

    report: BatchReport
    node_count: int
    best_value: float
    search_time_s: float
    calls: list[CallRecord] = field(default_factory=list)
    new_rows: list[dict[str, Any]] = field(init=False)
    updated_rows: list[dict[str, Any]] = field(init=False)
    call_nodes: list[int | None] = field(init=False)  # the node each call concerns

    def __post_init__(self) -> None:
        self.new_rows = [node_row("", n) for n in self.report.new_nodes]
        self.call_nodes = attribute_calls(self.calls, self.report.new_nodes)
        self.updated_rows = [
            {"id": n.id, **{name: getattr(n, name) for name in UPDATED_NODE_FIELDS}}
            for n in self.report.updated_nodes
        ]


class JobLifecycle:
    """The job's status transitions and the tree writes fenced by them."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    # --- a worker's delivery ----------------------------------------------------------------------

    def claim(
        self,
        job_id: str,
        worker_id: str,
        max_attempts: int,
        *,
        message_id: str | None = None,
        infra_retry: bool = False,
    ) -> ClaimedJob | ClaimRefused:
        """Take the job for this delivery: bump the lease, mark it running, plant the root node.

        ``message_id`` is the broker message's id: a job re-sent by the reconciler or a retry runs
        only from its newest message, so an old copy that turns up later is refused. A delivery of
        a job that was running (its worker died) counts towards poison only when the job stands at
        the iteration the previous delivery started from: a job that got further is not killing its
        worker, and ``infra_retry`` (the worker retrying after the database failed) never counts.
        """
        with transaction(self.sessions) as session:
            job = session.get(Job, job_id, with_for_update=True)
            if job is None:
                return ClaimRefused(None, f"no job {job_id}")
            if message_id is not None and job.message_id is not None and message_id != job.message_id:
                return ClaimRefused(
                    job.status, f"stale message {message_id}: the job was re-sent as {job.message_id}"
                )
            if JobStatus(job.status).finished:
                return ClaimRefused(job.status, f"job already {job.status}")
            if job.cancel_requested:
                _finish(job, JobStatus.CANCELLED, "cancelled")
                return ClaimRefused(job.status, "cancel requested before the job started")
            job.attempts += 1
            _lose_pending(job)  # an earlier delivery's calls that no commit took: spent, in no tree
            died = job.status == JobStatus.RUNNING.value and not infra_retry
            if died and job.claim_iteration == job.iterations:
                job.stalled_deliveries += 1
            else:
                job.stalled_deliveries = 0
            if job.stalled_deliveries >= max_attempts:
                error = (
                    f"poison: {job.stalled_deliveries} deliveries in a row died at iteration "
                    f"{job.iterations}; the job keeps killing its worker "
                    f"(last error: {job.error or 'none recorded'})"
                )
                _finish(job, JobStatus.FAILED, "error")
                job.error = error
                add_history(job, "poison", error)
                return ClaimRefused(job.status, job.error)
            if died:
                add_history(
                    job, "redelivered", f"delivery {job.attempts} resumes at iteration {job.iterations}"
                )
            job.claim_iteration = job.iterations
            job.heartbeat_at = utcnow()
            resumed = job.status == JobStatus.RUNNING.value
            job.status = JobStatus.RUNNING.value
            job.worker_id = worker_id
            job.started_at = job.started_at or utcnow()
            has_root = session.scalar(select(Node.id).where(Node.job_id == job_id, Node.node_index == 0))
            if has_root is None:
                root = Tree.new(job.objective, job.start_observation, job.start_url).root
                session.execute(insert(Node), [node_row(job_id, root)])
                job.node_count = 1
            return ClaimedJob(
                id=job.id,
                lease=job.attempts,
                objective=job.objective,
                start_url=job.start_url,
                start_observation=job.start_observation,
                settings=dict(job.settings),
                iterations=job.iterations,
                search_time_s=job.search_time_s,
                usage=Usage(prompt_tokens=job.prompt_tokens, completion_tokens=job.completion_tokens),
                cache_hits=job.cache_hits,
                cache_misses=job.cache_misses,
                cache_saved=job.cache_saved,
                resumed=resumed,
            )

    def save_batch(self, job_id: str, lease: int, write: BatchWrite) -> bool:
        """Commit one batch, or nothing (``LeaseLost`` when another delivery owns the job, or the
        batch was committed already: the selection count guards it).

        Returns the job's ``cancel_requested`` flag as of this commit, which saves the loop a
        round trip per batch.
        """
        report = write.report
        usage = report.usage
        failures = sum(1 for c in write.calls if c.outcome != CallOutcome.OK)
        settled = _settled(write.calls)
        with transaction(self.sessions) as session:
            if session.get_bind().dialect.name == "postgresql":
                session.execute(text("SET LOCAL synchronous_commit = off"))
            result = session.execute(
                update(Job)
                .where(Job.id == job_id, Job.attempts == lease, Job.iterations == report.iteration)
                .values(
                    iterations=report.iteration + len(report.selected),
                    node_count=write.node_count,
                    best_value=write.best_value,
                    search_time_s=write.search_time_s,
                    prompt_tokens=Job.prompt_tokens + usage.prompt_tokens,
                    completion_tokens=Job.completion_tokens + usage.completion_tokens,
                    cache_hits=Job.cache_hits + report.cache_hits,
                    cache_misses=Job.cache_misses + report.cache_misses,
                    cache_saved=Job.cache_saved + report.cache_saved,
                    model_calls=Job.model_calls + len(write.calls),
                    model_failures=Job.model_failures + failures,
                    **settled,
                    updated_at=utcnow(),
                    heartbeat_at=utcnow(),
                )
                .returning(Job.cancel_requested)
                .execution_options(synchronize_session=False)
            )
            cancel_requested = result.scalar_one_or_none()
            if cancel_requested is None:
                raise LeaseLost(f"job {job_id}: lease {lease} lost before selection {report.iteration}")
            if write.new_rows:
                session.execute(insert(Node), [{**row, "job_id": job_id} for row in write.new_rows])
            _update_nodes(session, job_id, write.updated_rows)
            if report.notes:
                _add_notes(session, job_id, report.notes)
            _add_calls(session, job_id, report.iteration, write.calls, write.call_nodes)
        return bool(cancel_requested)

    def finish(
        self,
        job_id: str,
        lease: int,
        status: JobStatus,
        stop_reason: str | None,
        *,
        trajectories: list[dict[str, Any]] | None = None,
        calls: list[CallRecord] | None = None,
        error: str | None = None,
        notes: list[str] | None = None,
    ) -> None:
        """End the job; its trajectories (replacing any earlier attempt's) land in the same transaction,
        with ``notes`` (what the job could not do, e.g. an extraction shortfall)."""
        calls = calls or []
        with transaction(self.sessions) as session:
            job = _fenced(session, job_id, lease)
            for call in calls:  # recorded as pending when they returned (services.search.spend)
                job.pending_prompt_tokens = max(job.pending_prompt_tokens - call.prompt_tokens, 0)
                job.pending_completion_tokens = max(job.pending_completion_tokens - call.completion_tokens, 0)
                job.pending_calls = max(job.pending_calls - 1, 0)
            _finish(job, status, stop_reason)
            job.error = error
            if notes:
                _add_notes(session, job_id, notes)
            if trajectories is not None:
                session.execute(delete(Trajectory).where(Trajectory.job_id == job_id))
                session.add_all(Trajectory(job_id=job_id, **t) for t in trajectories)
                job.trajectory_count = len(trajectories)
            for call in calls:
                job.prompt_tokens += call.prompt_tokens
                job.completion_tokens += call.completion_tokens
                job.model_calls += 1
                job.model_failures += call.outcome != CallOutcome.OK
            _add_calls(session, job_id, None, calls)

    def fail(self, job_id: str, lease: int | None, error: str) -> None:
        """Record an unexpected error; with ``lease`` None the job is failed whoever holds it."""
        with transaction(self.sessions) as session:
            job = (
                session.get(Job, job_id, with_for_update=True)
                if lease is None
                else _fenced(session, job_id, lease)
            )
            if job is None:
                return
            _finish(job, JobStatus.FAILED, "error")
            job.error = error

    def add_pending(self, job_id: str, calls: list[CallRecord]) -> None:
        """Add calls that just returned to the job's pending spend (``services.search.spend``). Not
        fenced by the lease: a delivery presumed dead that still calls models still spends."""
        with transaction(self.sessions) as session:
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.status == JobStatus.RUNNING.value)
                .values(
                    pending_prompt_tokens=Job.pending_prompt_tokens + sum(c.prompt_tokens for c in calls),
                    pending_completion_tokens=Job.pending_completion_tokens
                    + sum(c.completion_tokens for c in calls),
                    pending_calls=Job.pending_calls + len(calls),
                )
                .execution_options(synchronize_session=False)
            )

    def heartbeat(self, job_id: str, lease: int) -> bool:
        """The running delivery is alive (the reconciler re-queues a job whose heartbeat stops);
        False when the lease is gone."""
        with transaction(self.sessions) as session:
            result = session.execute(
                update(Job)
                .where(Job.id == job_id, Job.attempts == lease, Job.status == JobStatus.RUNNING.value)
                .values(heartbeat_at=utcnow())
                .execution_options(synchronize_session=False)
            )
            return result.rowcount == 1

    # --- the API's writes -------------------------------------------------------------------------

    def cancel(self, job_id: str) -> str | None:
        """Request the cancel; a queued job is cancelled at once. Returns the status it had, or None
        when there is no such job; a finished job is left as it is."""
        with transaction(self.sessions) as session:
            job = session.get(Job, job_id, with_for_update=True)
            if job is None or JobStatus(job.status).finished:
                return None if job is None else job.status
            status = job.status
            job.cancel_requested = True
            if job.status == JobStatus.QUEUED.value:
                _finish(job, JobStatus.CANCELLED, "cancelled")
            return status

    def fail_unqueued(self, job_ids: list[str], reason: str) -> None:
        """Stored jobs the broker did not take: failed with the reason, never left queued."""
        with transaction(self.sessions) as session:
            for job in session.scalars(select(Job).where(Job.id.in_(job_ids))):
                _finish(job, JobStatus.FAILED, None)
                job.error = reason
                add_history(job, "not_queued", reason)


def give_up(job: Job, error: str, now: datetime) -> None:
    """The reconciler's last word on a job stranded too often: failed at the sweep's ``now``, with
    why (the caller holds the row lock; a dead delivery's pending spend becomes lost spend)."""
    _finish(job, JobStatus.FAILED, "error")
    job.finished_at, job.error = now, error
    add_history(job, "gave_up", error)


def requeue(job: Job, message_id: str, reason: str, *, manual: bool, now: datetime) -> None:
    """Queued again under a new broker message: the reconciler's sweep, or a user's retry
    (``manual``, which starts the requeue and stall counts afresh). A running job's lease is
    bumped, which fences a worker that is only partitioned, not dead."""
    if job.status == JobStatus.RUNNING.value:
        job.attempts += 1
    if manual:
        job.requeues = 0
        job.stalled_deliveries = 0
    else:
        job.requeues += 1
    job.status, job.stop_reason, job.finished_at, job.error = JobStatus.QUEUED.value, None, None, None
    job.message_id, job.dispatched_at = message_id, now
    add_history(job, "retried" if manual else "requeued", reason)


def not_requeued(job: Job, reason: str, *, fail: bool) -> None:
    """The broker refused a re-send: recorded; a user's retry (``fail``) fails the job again."""
    add_history(job, "not_queued", reason)
    if fail and job.status == JobStatus.QUEUED.value:
        job.status, job.finished_at, job.error = JobStatus.FAILED.value, utcnow(), reason


def add_history(job: Job, event: str, reason: str) -> None:
    """Append one delivery event to the job's history (kept to the last 50)."""
    entry = {"at": utcnow().isoformat(), "event": event, "reason": reason}
    job.history = [*(job.history or []), entry][-50:]


def _add_notes(session: Session, job_id: str, notes: list[str]) -> None:
    job = session.get(Job, job_id)
    if job is not None:
        job.notes = [*(job.notes or []), *(n for n in notes if n not in (job.notes or []))]


def _settled(calls: list[CallRecord]) -> dict[str, Any]:
    """The commit's update of the pending spend: its calls leave it (they are in the batch now)."""

    def less(column: Any, amount: int) -> Any:
        return case((column > amount, column - amount), else_=0)

    return {
        "pending_prompt_tokens": less(Job.pending_prompt_tokens, sum(c.prompt_tokens for c in calls)),
        "pending_completion_tokens": less(
            Job.pending_completion_tokens, sum(c.completion_tokens for c in calls)
        ),
        "pending_calls": less(Job.pending_calls, len(calls)),
    }


def _lose_pending(job: Job) -> None:
    """Move the pending spend to the lost spend, saying so in the job's history."""
    if not job.pending_calls and not (job.pending_prompt_tokens or job.pending_completion_tokens):
        return
    tokens = job.pending_prompt_tokens + job.pending_completion_tokens
    job.lost_prompt_tokens += job.pending_prompt_tokens
    job.lost_completion_tokens += job.pending_completion_tokens
    job.lost_calls += job.pending_calls
    add_history(job, "lost_spend", f"{job.pending_calls} model calls ({tokens} tokens) in no committed batch")
    job.pending_prompt_tokens = job.pending_completion_tokens = job.pending_calls = 0


def _finish(job: Job, status: JobStatus, stop_reason: str | None) -> None:
    _lose_pending(job)
    job.status = status.value
    job.stop_reason = stop_reason
    job.finished_at = utcnow()


def _fenced(session: Session, job_id: str, lease: int) -> Job:
    job = session.get(Job, job_id, with_for_update=True)
    if job is None or job.attempts != lease:
        raise LeaseLost(f"job {job_id}: lease {lease} lost")
    return job


def _update_nodes(session: Session, job_id: str, nodes: list[dict[str, Any]]) -> None:
    if not nodes:
        return
    table = Node.__table__
    stmt = (
        table.update()
        .where(table.c.job_id == bindparam("b_job_id"), table.c.node_index == bindparam("b_node_index"))
        .values({name: bindparam(f"b_{name}") for name in (*UPDATED_NODE_FIELDS, "updated_at")})
    )
    now = utcnow()
    params = []
    for node in nodes:
        row = {f"b_{name}": node[name] for name in UPDATED_NODE_FIELDS}
        row.update(b_job_id=job_id, b_node_index=node["id"], b_updated_at=now)
        params.append(row)
    session.connection().execute(stmt, params)


def _add_calls(
    session: Session,
    job_id: str,
    iteration: int | None,
    calls: list[CallRecord],
    nodes: list[int | None] | None = None,
) -> None:
    nodes = nodes or [None] * len(calls)
    if calls:
        session.execute(
            insert(ModelCall),
            [
                {
                    "job_id": job_id,
                    "iteration": iteration,
                    "role": c.role,
                    "prompt_tokens": c.prompt_tokens,
                    "completion_tokens": c.completion_tokens,
                    "latency_s": c.latency_s,
                    "outcome": c.outcome.value,
                    "error": c.error,
                    "phase": c.phase,
                    "node_index": node,
                }
                for c, node in zip(calls, nodes, strict=True)
            ],
        )
