"""Every read of the job tables: lists, one job with its cost, its tree, its trajectories, the export.

The responses are read off the rows (``model_validate(row)``); only the cost by role is a query
of its own. An unknown job id is ``JobNotFound`` (a 404), never an empty answer.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from itertools import groupby
from typing import Any

from sqlalchemy import Connection, Engine, Select, case, func, select
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session, sessionmaker

from common.prompts.fit import TokenCounter
from services.search.jobs.errors import JobNotFound
from services.search.jobs.tables import CallOutcome, Job, ModelCall, Node, Trajectory, tree_node
from services.search.mcts import Tree
from services.search.schemas import (
    Cost,
    DeliveryEvent,
    JobDetail,
    JobPage,
    JobSummary,
    Progress,
    RoleCost,
    TrajectoryList,
    TrajectoryView,
    TreeNode,
    TreeView,
)
from services.search.trajectories.export import ExportStats, fit_records, jsonl_line, sft_records

log = logging.getLogger(__name__)
# the kind of the last line of an export the database cut short (the client must not keep the file)
EXPORT_CUT = "export_cut"

_TRAJECTORY_COLUMNS = ("ordinal", "kind", "node_path", "value", "messages")


class JobQueries:
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def list_jobs(
        self, *, status: str | None = None, task_id: str | None = None, limit: int = 50, offset: int = 0
    ) -> JobPage:
        query = select(Job)
        if status:
            query = query.where(Job.status == status)
        if task_id:
            query = query.where(Job.task_id == task_id)
        with self.sessions() as session:
            total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
            rows = session.scalars(
                query.order_by(Job.created_at.desc(), Job.id).limit(limit).offset(offset)
            ).all()
        next_offset = offset + len(rows) if offset + len(rows) < total else None
        items = [JobSummary.model_validate(r) for r in rows]
        return JobPage(items=items, total=total, limit=limit, offset=offset, next_offset=next_offset)

    def get(self, job_id: str) -> JobDetail:
        with self.sessions() as session:
            job = _job(session, job_id)
            by_role = _cost_by(session, job_id, ModelCall.role)
            by_phase = _cost_by(session, job_id, ModelCall.phase, ModelCall.role == "world_model")
        cost = Cost.model_validate(job).model_copy(
            update={"by_role": by_role, "world_model_by_phase": by_phase}
        )
        return JobDetail(
            **JobSummary.model_validate(job).model_dump(),
            settings=job.settings,
            attempts=job.attempts,
            worker_id=job.worker_id,
            started_at=job.started_at,
            updated_at=job.updated_at,
            progress=Progress.model_validate(job).timed(job.finished_at),
            cost=cost,
            notes=job.notes or [],
            requeues=job.requeues,
            heartbeat_at=job.heartbeat_at,
            history=[DeliveryEvent(**e) for e in job.history or []],
        )

    def tree(self, job_id: str) -> TreeView:
        with self.sessions() as session:
            job = _job(session, job_id)
            rows = session.scalars(_nodes(job_id)).all()
        return TreeView(
            job_id=job.id, objective=job.objective, nodes=[TreeNode.model_validate(r) for r in rows]
        )

    def search_tree(self, job_id: str, objective: str) -> Tree:
        """The job's search tree as far as it was committed (what a resumed job continues)."""
        with self.sessions() as session:
            rows = session.scalars(_nodes(job_id)).all()
        return Tree.from_nodes(objective, [tree_node(r) for r in rows])

    def cancel_requested(self, job_id: str) -> bool:
        with self.sessions() as session:
            return bool(session.scalar(select(Job.cancel_requested).where(Job.id == job_id)))

    @contextmanager
    def cancel_watch(self, job_id: str) -> Iterator[Callable[[], bool]]:
        """``requested()`` asks whether the job's cancel was requested, one query a time over one
        connection held for the watch (a search asks after every batch: no pool checkout each time).
        A connection the database dropped is opened again."""
        engine: Engine = self.sessions.kw["bind"]
        query = select(Job.cancel_requested).where(Job.id == job_id)
        stack = ExitStack()

        def connect() -> Connection:
            return stack.enter_context(engine.connect().execution_options(isolation_level="AUTOCOMMIT"))

        conn = connect()

        def requested() -> bool:
            nonlocal conn
            try:
                return bool(conn.scalar(query))
            except DBAPIError:
                conn = connect()
                return bool(conn.scalar(query))

        with stack:
            yield requested

    def trajectories(self, job_id: str, kind: str | None = None) -> TrajectoryList:
        with self.sessions() as session:
            _job(session, job_id)
            query = select(Trajectory).where(Trajectory.job_id == job_id)
            if kind:
                query = query.where(Trajectory.kind == kind)
            rows = session.scalars(query.order_by(Trajectory.ordinal)).all()
        return TrajectoryList(job_id=job_id, items=[TrajectoryView.model_validate(r) for r in rows])

    def export_lines(
        self,
        *,
        job_id: str | None = None,
        kind: str | None = None,
        status: str | None = None,
        task_id: str | None = None,
        min_value: float | None = None,
        unfinished: bool = False,
        max_tokens: int | None = None,
        count: TokenCounter | None = None,
        stats: ExportStats | None = None,
    ) -> Iterator[str]:
        """SFT records as JSON Lines: one per distinct trajectory step of a job (``sft_records``),
        fitted into ``max_tokens`` under ``count`` (``fit_records``); trajectories that do not end
        in ``stop`` are left out (and counted in ``stats.unfinished``) unless ``unfinished``.

        Checks the job first (so an unknown id is a 404, not an empty stream), then streams rows in
        chunks so an export of a whole cluster's output never sits in memory at once.
        """
        stats = stats if stats is not None else ExportStats()
        if job_id is not None:
            with self.sessions() as session:
                _job(session, job_id)
        query = select(Trajectory, Job.task_id).join(Job, Job.id == Trajectory.job_id)
        if job_id is not None:
            query = query.where(Trajectory.job_id == job_id)
        if kind:
            query = query.where(Trajectory.kind == kind)
        if status:
            query = query.where(Job.status == status)
        if task_id:
            query = query.where(Job.task_id == task_id)
        if min_value is not None:
            query = query.where(Trajectory.value >= min_value)
        if not unfinished:
            left_out = query.where(Trajectory.finished.is_(False))
            query = query.where(Trajectory.finished.is_(True))
        query = query.order_by(Job.created_at, Job.id, Trajectory.ordinal).execution_options(yield_per=100)

        def records() -> Iterator[dict[str, Any]]:
            with self.sessions() as session:
                if not unfinished:
                    stats.unfinished = (
                        session.scalar(select(func.count()).select_from(left_out.subquery())) or 0
                    )
                for (job, task), rows in groupby(session.execute(query), lambda r: (r[0].job_id, r[1])):
                    stored = ({c: getattr(row, c) for c in _TRAJECTORY_COLUMNS} for row, _ in rows)
                    yield from sft_records(stored, job_id=job, task_id=task)

        def stream() -> Iterator[str]:
            """The fitted records; a database that fails mid-stream (the 200 is sent already) ends
            it with one ``{"error", "kind": "export_cut"}`` line, so the client knows the file is short."""
            sent = 0
            try:
                for record in fit_records(records(), stats, max_tokens=max_tokens, count=count):
                    yield jsonl_line(record)
                    sent += 1
            except DBAPIError as exc:
                log.error("export cut short after %d records", sent, exc_info=True)
                reason = str(exc.orig or exc).strip().splitlines()[0][:300]
                yield jsonl_line(
                    {
                        "error": f"export cut short after {sent} records: the database failed "
                        f"({type(exc.orig or exc).__name__}: {reason})",
                        "kind": EXPORT_CUT,
                    }
                )

        return stream()


def _job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise JobNotFound(f"no job with id {job_id!r}")
    return job


def _nodes(job_id: str) -> Select[tuple[Node]]:
    return select(Node).where(Node.job_id == job_id).order_by(Node.node_index)


def _cost_by(session: Session, job_id: str, key: Any, *where: Any) -> dict[str, RoleCost]:
    """The job's model calls summed by ``key`` (a column); rows without a key are left out."""
    failed = func.sum(case((ModelCall.outcome != CallOutcome.OK.value, 1), else_=0))
    rows = session.execute(
        select(
            key,
            func.count(),
            failed,
            func.sum(ModelCall.prompt_tokens),
            func.sum(ModelCall.completion_tokens),
            func.sum(ModelCall.latency_s),
        )
        .where(ModelCall.job_id == job_id, key.is_not(None), *where)
        .group_by(key)
    ).all()
    return {
        name: RoleCost(
            calls=calls,
            failures=int(failures or 0),
            prompt_tokens=int(prompt or 0),
            completion_tokens=int(completion or 0),
            latency_s=float(latency or 0.0),
        )
        for name, calls, failures, prompt, completion, latency in rows
    }
