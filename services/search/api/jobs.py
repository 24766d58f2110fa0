"""``/v1/jobs``: submit (one or a task-config file), list, read and cancel jobs."""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.concurrency import run_in_threadpool

from services.http import ApiError
from services.search.api.deps import CountersDep, ServiceDep, require_token
from services.search.api.errors import ERRORS, JSONL, MAX_OFFSET
from services.search.schemas import (
    BulkResult,
    JobCreate,
    JobDetail,
    JobPage,
    JobStatusName,
    JobSummary,
    SearchOptions,
    StoredText,
)

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[Depends(require_token)], responses=ERRORS)
# Ids and filters are compared with stored text, which holds no NUL: one is refused, not sent on.
JobId = Annotated[StoredText, Path()]


@router.post("", status_code=201, summary="Submit one search job")
def submit(request: JobCreate, service: ServiceDep, counters: CountersDep) -> JobSummary:
    job = service.submit(request)
    counters.submitted.inc()
    return job


@router.post(
    "/bulk",
    status_code=201,
    summary="Submit one job per config of a WebArena task-config file",
    description="The body is the file itself: a JSON list of configs, one config, or JSON Lines. "
    "Each config needs `intent` (or `intents`), `start_url` and the start page in `state`; a "
    "config without them is listed in `rejected` with its reason. Query parameters set the "
    "knobs of every job.",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"type": "array", "items": {"type": "object"}}},
                JSONL: {"schema": {"type": "string"}},
            },
        }
    },
)
async def submit_bulk(
    request: Request, options: Annotated[SearchOptions, Query()], service: ServiceDep, counters: CountersDep
) -> BulkResult:
    body = await request.body()
    result = await run_in_threadpool(service.submit_bulk, body, options)
    counters.submitted.inc(len(result.accepted))
    counters.rejected.inc(len(result.rejected))
    if not result.accepted:
        reasons = "; ".join(f"config {r.index}: {r.reason}" for r in result.rejected)
        raise ApiError(422, f"no usable task config ({reasons})", "invalid_job")
    return result


@router.get("", summary="List jobs")
def list_jobs(
    service: ServiceDep,
    status: JobStatusName | None = None,
    task_id: StoredText | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> JobPage:
    return service.list_jobs(status=status, task_id=task_id, limit=limit, offset=offset)


@router.get("/{job_id}", summary="One job with its progress and cost")
def get_job(job_id: JobId, service: ServiceDep) -> JobDetail:
    return service.get(job_id)


@router.post("/{job_id}/cancel", summary="Cancel a job (a running one stops after its current batch)")
def cancel(job_id: JobId, service: ServiceDep) -> JobDetail:
    return service.cancel(job_id)


@router.post(
    "/{job_id}/retry",
    summary="Re-queue a failed or stranded job (it resumes from its tree)",
    description="A failed job, a queued job its broker message never reached within "
    "`search.queued_grace_s`, or a running job whose worker sent no heartbeat for "
    "`search.lease_timeout_s`. Any other job answers 409 with the reason; a broker that does not "
    "take the new message answers 503.",
)
def retry(job_id: JobId, service: ServiceDep) -> JobDetail:
    return service.retry(job_id)
