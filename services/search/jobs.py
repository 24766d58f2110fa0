"""The job service: everything the REST API does, as plain methods tests and the CLI can call.

The API layer only maps HTTP to these methods and ``JobError`` to status codes; every rule (what a
valid start page is, when a job may be cancelled, what a page of results holds) lives here.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from typing import Any

from kombu.utils.url import maybe_sanitize_url
from sqlalchemy import case, func, select
from sqlalchemy.orm import Session, sessionmaker

from common.db import CallOutcome, Job, JobStatus, ModelCall, Node, Trajectory, transaction
from common.db.base import utcnow
from common.job_spec import SearchOptions, resolve
from common.observation import parse_observation
from common.settings import Settings
from services.search.schemas import (
    BulkResult,
    Cost,
    JobCreate,
    JobDetail,
    JobPage,
    JobSummary,
    Progress,
    RejectedConfig,
    RoleCost,
    TrajectoryList,
    TrajectoryStepView,
    TrajectoryView,
    TreeNode,
    TreeView,
)
from services.search.tasks_io import TaskFileError, config_jobs, parse_task_file
from services.search.trajectories.export import messages_key


class JobError(Exception):
    """A request the service refuses; ``status`` is the HTTP status the API answers with."""

    status = 400
    kind = "bad_request"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class JobNotFound(JobError):
    status = 404
    kind = "not_found"


class InvalidJob(JobError):
    status = 422
    kind = "invalid_job"


class JobConflict(JobError):
    status = 409
    kind = "conflict"


class QueueUnavailable(JobError):
    status = 503
    kind = "queue_unavailable"


def start_page_problem(text: str) -> str | None:
    """Why ``text`` cannot be a start page, or None when the world model can work from it."""
    try:
        observation = parse_observation(text)
    except ValueError as exc:
        return f"the start page is not a WebArena accessibility tree: {exc}"
    if not observation.elements:
        return "the start page has no elements: expected lines like \"[1234] link 'Home'\""
    return None


Enqueue = Callable[[str], None]


class JobService:
    """Jobs over one database; ``enqueue(job_id)`` hands a stored job to the workers."""

    def __init__(self, sessions: sessionmaker[Session], settings: Settings, enqueue: Enqueue) -> None:
        self.sessions = sessions
        self.settings = settings
        self.enqueue = enqueue

    # --- submission -------------------------------------------------------------------------------

    def submit(self, request: JobCreate, task_config: dict[str, Any] | None = None) -> JobSummary:
        problem = start_page_problem(request.observation)
        if problem:
            raise InvalidJob(problem)
        return self._create([(request, task_config)])[0]

    def submit_bulk(self, body: bytes | str, options: SearchOptions) -> BulkResult:
        """One job per usable config; every other config is reported with its reason."""
        try:
            configs = parse_task_file(body)
        except TaskFileError as exc:
            raise InvalidJob(str(exc)) from exc
        jobs, rejections = config_jobs(configs, options)
        rejected = [RejectedConfig(index=r.index, task_id=r.task_id, reason=r.reason) for r in rejections]
        accepted_input = []
        for job in jobs:
            problem = start_page_problem(job.request.observation)
            if problem:
                rejected.append(RejectedConfig(index=job.index, task_id=job.request.task_id, reason=problem))
            else:
                accepted_input.append((job.request, job.task_config))
        rejected.sort(key=lambda r: r.index)
        accepted = self._create(accepted_input) if accepted_input else []
        return BulkResult(accepted=accepted, rejected=rejected)

    def _create(self, requests: list[tuple[JobCreate, dict[str, Any] | None]]) -> list[JobSummary]:
        """Store the jobs, then queue them; a job the broker refuses is failed with the reason."""
        defaults = self.settings.search.job_defaults()
        with transaction(self.sessions) as session:
            rows = [
                Job(
                    objective=req.objective,
                    start_url=req.start_url,
                    start_observation=req.observation,
                    task_id=req.task_id,
                    task_config=config,
                    settings=resolve(defaults, req).model_dump(),
                )
                for req, config in requests
            ]
            session.add_all(rows)
        for i, row in enumerate(rows):
            try:
                self.enqueue(row.id)
            except Exception as exc:
                # The broker is gone: this job and every one not yet sent are failed, not left queued.
                unsent = [r.id for r in rows[i:]]
                self._fail_unqueued(unsent, exc)
                broker = maybe_sanitize_url(self.settings.broker_url)
                raise QueueUnavailable(
                    f"{len(unsent)} of {len(rows)} jobs are stored but could not be queued "
                    f"(marked failed, first {unsent[0]}): the broker at {broker} did not take them ({exc}). "
                    "Check that RabbitMQ runs there (the search API's WEBSYNTH_BROKER_URL), "
                    "then submit again"
                ) from exc
        return [_summary(row) for row in rows]

    def _fail_unqueued(self, job_ids: list[str], exc: Exception) -> None:
        with transaction(self.sessions) as session:
            for job in session.scalars(select(Job).where(Job.id.in_(job_ids))):
                job.status = JobStatus.FAILED.value
                job.error = f"could not be queued: {exc}"
                job.finished_at = utcnow()

    # --- reading ----------------------------------------------------------------------------------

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
        items = [_summary(r) for r in rows]
        return JobPage(items=items, total=total, limit=limit, offset=offset, next_offset=next_offset)

    def get(self, job_id: str) -> JobDetail:
        with self.sessions() as session:
            job = self._job(session, job_id)
            by_role = self._cost_by_role(session, job_id)
        return _detail(job, by_role)

    def tree(self, job_id: str) -> TreeView:
        with self.sessions() as session:
            job = self._job(session, job_id)
            rows = session.scalars(select(Node).where(Node.job_id == job_id).order_by(Node.node_index)).all()
        return TreeView(job_id=job.id, objective=job.objective, nodes=[_tree_node(r) for r in rows])

    def trajectories(self, job_id: str, kind: str | None = None) -> TrajectoryList:
        with self.sessions() as session:
            self._job(session, job_id)
            query = select(Trajectory).where(Trajectory.job_id == job_id)
            if kind:
                query = query.where(Trajectory.kind == kind)
            rows = session.scalars(query.order_by(Trajectory.ordinal)).all()
        return TrajectoryList(job_id=job_id, items=[_trajectory(r) for r in rows])

    def export_lines(
        self,
        *,
        job_id: str | None = None,
        kind: str | None = None,
        status: str | None = None,
        task_id: str | None = None,
        min_value: float | None = None,
    ) -> Iterator[str]:
        """SFT records as JSON Lines: one record per distinct trajectory step of a job, ``messages``
        + metadata (see ``services.search.trajectories.export`` on the de-duplication).

        TRL's SFTTrainer reads the ``messages`` column as a conversational dataset; LLaMA-Factory
        reads it with ``"formatting": "sharegpt"`` and openai-style tags.

        Checks the job first (so an unknown id is a 404, not an empty stream), then streams rows in
        chunks so an export of a whole cluster's output never sits in memory at once.
        """
        if job_id is not None:
            with self.sessions() as session:
                self._job(session, job_id)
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
        query = query.order_by(Job.created_at, Job.id, Trajectory.ordinal).execution_options(yield_per=100)

        def stream() -> Iterator[str]:
            seen: set[bytes] = set()  # one job's chats: a step shared by trajectories goes out once
            job = None
            with self.sessions() as session:
                for row, row_task_id in session.execute(query):
                    if row.job_id != job:
                        job, seen = row.job_id, set()
                    for record in sft_records(row, row_task_id):
                        key = messages_key(record["messages"])
                        if key not in seen:
                            seen.add(key)
                            yield json.dumps(record, ensure_ascii=False) + "\n"

        return stream()

    # --- control ----------------------------------------------------------------------------------

    def cancel(self, job_id: str) -> JobDetail:
        """A queued job is cancelled at once; a running one stops after its current iteration."""
        with transaction(self.sessions) as session:
            job = self._job(session, job_id, for_update=True)
            if JobStatus(job.status).finished:
                raise JobConflict(f"job {job_id} has already finished ({job.status})")
            job.cancel_requested = True
            if job.status == JobStatus.QUEUED.value:
                job.status = JobStatus.CANCELLED.value
                job.stop_reason = "cancelled"
                job.finished_at = utcnow()
        return self.get(job_id)

    # --- helpers ----------------------------------------------------------------------------------

    @staticmethod
    def _job(session: Session, job_id: str, *, for_update: bool = False) -> Job:
        job = session.get(Job, job_id, with_for_update=for_update)
        if job is None:
            raise JobNotFound(f"no job with id {job_id!r}")
        return job

    @staticmethod
    def _cost_by_role(session: Session, job_id: str) -> dict[str, RoleCost]:
        failed = func.sum(case((ModelCall.outcome != CallOutcome.OK.value, 1), else_=0))
        rows = session.execute(
            select(
                ModelCall.role,
                func.count(),
                failed,
                func.sum(ModelCall.prompt_tokens),
                func.sum(ModelCall.completion_tokens),
                func.sum(ModelCall.latency_s),
            )
            .where(ModelCall.job_id == job_id)
            .group_by(ModelCall.role)
        ).all()
        return {
            role: RoleCost(
                calls=calls,
                failures=int(failures or 0),
                prompt_tokens=int(prompt or 0),
                completion_tokens=int(completion or 0),
                latency_s=float(latency or 0.0),
            )
            for role, calls, failures, prompt, completion, latency in rows
        }


def _summary(job: Job) -> JobSummary:
    return JobSummary(
        id=job.id,
        status=job.status,  # type: ignore[arg-type]
        objective=job.objective,
        start_url=job.start_url,
        task_id=job.task_id,
        stop_reason=job.stop_reason,
        cancel_requested=job.cancel_requested,
        error=job.error,
        iterations=job.iterations,
        nodes=job.node_count,
        best_value=job.best_value,
        created_at=job.created_at,
        finished_at=job.finished_at,
    )


def _detail(job: Job, by_role: dict[str, RoleCost]) -> JobDetail:
    return JobDetail(
        **_summary(job).model_dump(),
        settings=job.settings,
        attempts=job.attempts,
        worker_id=job.worker_id,
        started_at=job.started_at,
        updated_at=job.updated_at,
        progress=Progress(
            iterations=job.iterations,
            nodes=job.node_count,
            best_value=job.best_value,
            cache_hits=job.cache_hits,
            cache_misses=job.cache_misses,
            trajectories=job.trajectory_count,
            search_time_s=job.search_time_s,
        ),
        cost=Cost(
            prompt_tokens=job.prompt_tokens,
            completion_tokens=job.completion_tokens,
            total_tokens=job.total_tokens,
            model_calls=job.model_calls,
            model_failures=job.model_failures,
            by_role=by_role,
        ),
    )


def _tree_node(row: Node) -> TreeNode:
    return TreeNode(
        id=row.node_index,
        parent_id=row.parent_index,
        depth=row.depth,
        action=row.action,
        reasoning=row.reasoning,
        observation=row.observation,
        url=row.url,
        score=row.score,
        reason=row.reason,
        reward_value=row.reward_value,
        value=row.value,
        visits=row.visits,
        terminal=row.terminal,
        terminal_reason=row.terminal_reason,
        expanded=row.expanded,
        unexpandable_reason=row.unexpandable_reason,
    )


def _trajectory(row: Trajectory) -> TrajectoryView:
    return TrajectoryView(
        ordinal=row.ordinal,
        kind=row.kind,  # type: ignore[arg-type]
        node_path=row.node_path,
        value=row.value,
        steps=[TrajectoryStepView.model_validate(step) for step in row.messages],
    )


def sft_records(row: Trajectory, task_id: str | None) -> Iterator[dict[str, Any]]:
    """The stored trajectory's SFT records, in the shape of ``services.search.trajectories.sft_records``."""
    for step_index, step in enumerate(row.messages):
        yield {
            "messages": step["messages"],
            "job_id": row.job_id,
            "task_id": task_id,
            "kind": row.kind,
            "trajectory_index": row.ordinal,
            "step_index": step_index,
            "node_path": row.node_path,
            "node_id": step["node_id"],
            "action": step["action"],
            "value": row.value,
        }
