"""The job service: what the REST API and the CLI do with jobs, as plain methods tests can call.

Reads are ``JobQueries``'; status writes are ``JobLifecycle``'s. What is left here is submission
(what a valid start page is, storing the resolved spec, handing the job to the broker) and the
cancel rule. The API only maps HTTP to these methods and ``JobError`` to status codes.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from typing import Any

from kombu.utils.url import maybe_sanitize_url
from sqlalchemy.orm import Session, sessionmaker

from common.db import transaction
from common.db.base import utcnow
from common.job_spec import SearchOptions, resolve
from common.observation import parse_observation
from common.settings import Settings
from services.search.jobs.errors import (
    InputTooLarge,
    InvalidJob,
    JobConflict,
    JobNotFound,
    QueueUnavailable,
)
from services.search.jobs.lifecycle import JobLifecycle
from services.search.jobs.queries import JobQueries
from services.search.jobs.reconciler import Reconciler
from services.search.jobs.tables import Job
from services.search.schemas import BulkResult, JobCreate, JobDetail, JobSummary, RejectedConfig
from services.search.tasks_io import TaskFileError, config_jobs, parse_task_file, start_url_problem


def start_page_problem(text: str) -> str | None:
    """Why ``text`` cannot be a start page, or None when the world model can work from it."""
    try:
        observation = parse_observation(text)
    except ValueError as exc:
        return f"the start page is not a WebArena accessibility tree: {exc}"
    if not observation.elements:
        return "the start page has no elements: expected lines like \"[1234] link 'Home'\""
    return None


# (job_id, message_id): hands a stored job to the workers; raises when the broker did not confirm it
Enqueue = Callable[[str, str], None]


class JobService(JobQueries):
    """Jobs over one database; ``enqueue(job_id, message_id)`` hands a stored job to the workers,
    ``ready_messages()`` counts the messages waiting in the broker (the reconciler's evidence)."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        settings: Settings,
        enqueue: Enqueue,
        ready_messages: Callable[[], int] = lambda: 0,
    ) -> None:
        super().__init__(sessions)
        self.settings = settings
        self.enqueue = enqueue
        self.lifecycle = JobLifecycle(sessions)
        self.reconciler = Reconciler(sessions, settings, enqueue, ready_messages)

    def submit(self, request: JobCreate, task_config: dict[str, Any] | None = None) -> JobSummary:
        self._check_page_size(request.observation)
        problem = start_url_problem(request.start_url) or start_page_problem(request.observation)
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
        limit = self.settings.search.max_bulk_jobs
        if len(jobs) > limit:
            raise InputTooLarge(
                f"the file makes {len(jobs)} jobs, over the limit of {limit} per bulk submit "
                "(WEBSYNTH_SEARCH__MAX_BULK_JOBS): split it into smaller files"
            )
        rejected = [RejectedConfig(index=r.index, task_id=r.task_id, reason=r.reason) for r in rejections]
        accepted_input = []
        for job in jobs:
            problem = self._page_size_problem(job.request.observation) or start_page_problem(
                job.request.observation
            )
            if problem:
                rejected.append(RejectedConfig(index=job.index, task_id=job.request.task_id, reason=problem))
            else:
                accepted_input.append((job.request, job.task_config))
        rejected.sort(key=lambda r: r.index)
        accepted = self._create(accepted_input) if accepted_input else []
        return BulkResult(accepted=accepted, rejected=rejected)

    def _page_size_problem(self, page: str) -> str | None:
        size, limit = len(page.encode()), self.settings.search.max_start_page_bytes
        if size <= limit:
            return None
        return (
            f"the start page is {size} bytes, over the limit of {limit} bytes "
            "(WEBSYNTH_SEARCH__MAX_START_PAGE_BYTES)"
        )

    def _check_page_size(self, page: str) -> None:
        if problem := self._page_size_problem(page):
            raise InputTooLarge(problem)

    def cancel(self, job_id: str) -> JobDetail:
        """A queued job is cancelled at once; a running one stops after its current batch."""
        before = self.lifecycle.cancel(job_id)
        if before is None:
            raise JobNotFound(f"no job with id {job_id!r}")
        if before in ("succeeded", "failed", "cancelled"):
            raise JobConflict(f"job {job_id} has already finished ({before})")
        return self.get(job_id)

    def retry(self, job_id: str) -> JobDetail:
        """Re-send a failed or stranded job (see ``jobs.reconciler``); it resumes from its tree."""
        self.reconciler.retry(job_id)
        return self.get(job_id)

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
                    message_id=str(uuid.uuid4()),
                    dispatched_at=utcnow(),
                )
                for req, config in requests
            ]
            session.add_all(rows)
        for i, row in enumerate(rows):
            try:
                self.enqueue(row.id, row.message_id)
            except Exception as exc:
                # The broker is gone: this job and every one not yet sent are failed, not left queued.
                unsent = [r.id for r in rows[i:]]
                self.lifecycle.fail_unqueued(unsent, f"could not be queued: {exc}")
                broker = maybe_sanitize_url(self.settings.broker_url)
                raise QueueUnavailable(
                    f"{len(unsent)} of {len(rows)} jobs are stored but could not be queued "
                    f"(marked failed, first {unsent[0]}): the broker at {broker} did not take them ({exc}). "
                    "Check that RabbitMQ runs there (the search API's WEBSYNTH_BROKER_URL), "
                    "then submit again"
                ) from exc
        return [JobSummary.model_validate(row) for row in rows]
