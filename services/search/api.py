"""The search service's REST API: a thin HTTP layer over ``JobService``.

Run with ``websynth serve search`` (uvicorn). Every ``/v1`` route needs ``Authorization: Bearer``
when ``WEBSYNTH_SEARCH__AUTH_TOKEN`` is set; ``/healthz``, ``/metrics`` and the docs do not.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations at runtime.

import logging
from typing import Annotated, Literal

from fastapi import Depends, FastAPI, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response, StreamingResponse
from prometheus_client import CONTENT_TYPE_LATEST, Counter
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError

from common.db import make_engine, session_factory
from common.db.errors import database_problem
from common.schemas import ErrorBody
from common.settings import Settings, get_settings
from evaluation.api import evaluation_router
from services.http import (
    ApiError,
    BodySizeLimitMiddleware,
    MetricsMiddleware,
    ServiceMetrics,
    bearer_auth,
    error_response,
    install_error_handlers,
)
from services.search.jobs import JobError, JobService
from services.search.schemas import (
    BulkResult,
    JobCreate,
    JobDetail,
    JobPage,
    JobStatusName,
    JobSummary,
    SearchOptions,
    StoredText,
    TrajectoryList,
    TreeView,
)
from services.search.worker import enqueue_job, make_celery

JSONL = "application/jsonl"
ERRORS = {
    code: {"model": ErrorBody, "description": text_}
    for code, text_ in {
        401: "missing or wrong bearer token",
        404: "no such job",
        409: "the job has already finished",
        413: "body too large",
        422: "the request is invalid (the detail says why)",
        503: "the job queue or the database is unreachable",
    }.items()
}
log = logging.getLogger(__name__)
TrajectoryKindName = Literal["valuable", "rollback"]
MAX_OFFSET = 2**63 - 1  # the database's OFFSET is a 64-bit integer
# Ids and filters are compared with stored text, which holds no NUL: one is refused, not sent on.
JobId = Annotated[StoredText, Path()]


def create_app(settings: Settings | None = None, service: JobService | None = None) -> FastAPI:
    """The API over ``service`` (default: the configured database and broker)."""
    settings = settings or get_settings()
    if service is None:
        celery_app = make_celery(settings)
        service = JobService(
            session_factory(make_engine(settings.database_url)),
            settings,
            enqueue_job(celery_app, settings.search.queue),
        )
    metrics = ServiceMetrics("search")
    submitted = Counter("websynth_jobs_submitted", "Jobs accepted", registry=metrics.registry)
    rejected = Counter("websynth_jobs_rejected", "Submissions or configs refused", registry=metrics.registry)

    app = FastAPI(
        title="WebSynthesis search",
        version="1",
        description="Submit WebMCTS search jobs, follow their progress, and export the trajectories "
        "they find as SFT data.",
    )
    install_error_handlers(app, metrics)

    @app.exception_handler(JobError)
    async def on_job_error(_: Request, exc: JobError) -> JSONResponse:
        metrics.error(exc.kind)
        if exc.status == 422:
            rejected.inc()
        return error_response(exc.status, exc.detail, exc.kind)

    @app.exception_handler(DBAPIError)
    async def on_database_error(_: Request, exc: DBAPIError) -> JSONResponse:
        """A database that is down, missing or not migrated is a 503 that says so, not a 500."""
        problem = database_problem(exc, settings.database_url)
        if problem is None:
            log.error("database error", exc_info=exc)
            metrics.error("internal")
            return error_response(500, f"internal error ({type(exc).__name__})", "internal")
        metrics.error("unavailable")
        return error_response(503, problem, "unavailable")

    auth = [Depends(bearer_auth(settings.search.auth_token))]
    app.include_router(evaluation_router(service.sessions), dependencies=auth)

    @app.get("/healthz", tags=["ops"])
    def healthz() -> dict[str, str]:
        try:
            with service.sessions() as session:
                session.execute(text("SELECT 1"))
        except Exception as exc:
            raise ApiError(503, f"database unreachable: {type(exc).__name__}", "unavailable") from exc
        return {"status": "ok", "role": "search"}

    @app.get("/metrics", tags=["ops"], response_class=Response)
    def prometheus() -> Response:
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)

    @app.post(
        "/v1/jobs",
        status_code=201,
        dependencies=auth,
        responses=ERRORS,
        tags=["jobs"],
        summary="Submit one search job",
    )
    def submit(request: JobCreate) -> JobSummary:
        job = service.submit(request)
        submitted.inc()
        return job

    @app.post(
        "/v1/jobs/bulk",
        status_code=201,
        dependencies=auth,
        responses=ERRORS,
        tags=["jobs"],
        summary="Submit one job per config of a WebArena task-config file",
        description="The body is the file itself: a JSON list of configs, one config, or JSON Lines. "
        "Each config needs `intent` (or `intents`), `start_url` and the start page in `state`; a "
        "config without them is listed in `rejected` with its reason. Query parameters set the "
        "budgets of every job.",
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
    async def submit_bulk(request: Request, options: Annotated[SearchOptions, Query()]) -> BulkResult:
        body = await request.body()
        result = await run_in_threadpool(service.submit_bulk, body, options)
        submitted.inc(len(result.accepted))
        rejected.inc(len(result.rejected))
        if not result.accepted:
            reasons = "; ".join(f"config {r.index}: {r.reason}" for r in result.rejected)
            raise ApiError(422, f"no usable task config ({reasons})", "invalid_job")
        return result

    @app.get("/v1/jobs", dependencies=auth, responses=ERRORS, tags=["jobs"], summary="List jobs")
    def list_jobs(
        status: JobStatusName | None = None,
        task_id: StoredText | None = None,
        limit: Annotated[int, Query(ge=1, le=500)] = 50,
        offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
    ) -> JobPage:
        return service.list_jobs(status=status, task_id=task_id, limit=limit, offset=offset)

    @app.get(
        "/v1/jobs/{job_id}",
        dependencies=auth,
        responses=ERRORS,
        tags=["jobs"],
        summary="One job with its progress and cost",
    )
    def get_job(job_id: JobId) -> JobDetail:
        return service.get(job_id)

    @app.post(
        "/v1/jobs/{job_id}/cancel",
        dependencies=auth,
        responses=ERRORS,
        tags=["jobs"],
        summary="Cancel a job (a running one stops after its current iteration)",
    )
    def cancel(job_id: JobId) -> JobDetail:
        return service.cancel(job_id)

    @app.get(
        "/v1/jobs/{job_id}/tree",
        dependencies=auth,
        responses=ERRORS,
        tags=["results"],
        summary="The job's search tree",
    )
    def tree(job_id: JobId) -> TreeView:
        return service.tree(job_id)

    @app.get(
        "/v1/jobs/{job_id}/trajectories",
        dependencies=auth,
        responses=ERRORS,
        tags=["results"],
        summary="The valuable and rollback trajectories extracted from the tree",
    )
    def trajectories(job_id: JobId, kind: TrajectoryKindName | None = None) -> TrajectoryList:
        return service.trajectories(job_id, kind)

    @app.get(
        "/v1/jobs/{job_id}/export.jsonl",
        dependencies=auth,
        responses=ERRORS,
        tags=["results"],
        response_class=StreamingResponse,
        summary="One job's trajectories as SFT JSON Lines",
    )
    def export_job(
        job_id: JobId, kind: TrajectoryKindName | None = None, min_value: float | None = None
    ) -> StreamingResponse:
        lines = service.export_lines(job_id=job_id, kind=kind, min_value=min_value)
        return StreamingResponse(lines, media_type=JSONL)

    @app.get(
        "/v1/export.jsonl",
        dependencies=auth,
        responses=ERRORS,
        tags=["results"],
        response_class=StreamingResponse,
        summary="SFT JSON Lines over all matching jobs",
    )
    def export_all(
        kind: TrajectoryKindName | None = None,
        status: JobStatusName | None = None,
        task_id: StoredText | None = None,
        min_value: float | None = None,
    ) -> StreamingResponse:
        lines = service.export_lines(kind=kind, status=status, task_id=task_id, min_value=min_value)
        return StreamingResponse(lines, media_type=JSONL)

    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.search.max_request_bytes)
    app.add_middleware(
        MetricsMiddleware, metrics=metrics, paths=lambda: {getattr(r, "path", "") for r in app.router.routes}
    )
    return app


def app_from_env() -> FastAPI:
    """The app configured by ``WEBSYNTH_*`` (the uvicorn factory of ``websynth serve search``)."""
    return create_app(Settings())
