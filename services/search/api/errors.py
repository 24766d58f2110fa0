"""The search API's documented error answers and the mapping of the job service's errors."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError

from common.db.errors import database_problem
from common.schemas import ErrorBody
from services.http import error_response
from services.search.jobs import JobError

log = logging.getLogger(__name__)
JSONL = "application/jsonl"
MAX_OFFSET = 2**63 - 1  # the database's OFFSET is a 64-bit integer
ERRORS: dict[int | str, dict[str, object]] = {
    code: {"model": ErrorBody, "description": text}
    for code, text in {
        401: "missing or wrong bearer token",
        404: "no such job",
        409: "the job has already finished",
        413: "body too large",
        422: "the request is invalid (the detail says why)",
        503: "the job queue or the database is unreachable",
    }.items()
}


def install_job_errors(app: FastAPI) -> None:
    """``JobError`` to its status; a database that is down, missing or not migrated to a 503 that
    says so (``common.db.errors.database_problem``), not a 500."""

    @app.exception_handler(JobError)
    async def on_job_error(request: Request, exc: JobError) -> JSONResponse:
        request.app.state.metrics.error(exc.kind)
        if exc.status == 422:
            request.app.state.counters.rejected.inc()
        return error_response(exc.status, exc.detail, exc.kind)

    @app.exception_handler(DBAPIError)
    async def on_database_error(request: Request, exc: DBAPIError) -> JSONResponse:
        metrics = request.app.state.metrics
        problem = database_problem(exc, request.app.state.settings.database_url)
        if problem is None:
            log.error("database error", exc_info=exc)
            metrics.error("internal")
            return error_response(500, f"internal error ({type(exc).__name__})", "internal")
        metrics.error("unavailable")
        return error_response(503, problem, "unavailable")
