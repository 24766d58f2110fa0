"""The search service's REST API: routers per resource (``jobs``, ``results``, ``ops``) over
``JobService``, with typed dependencies (``deps``) and the token as a router-level dependency.

Run with ``websynth serve search`` (uvicorn factory ``services.search.api:app_from_env``). Every
``/v1`` route needs ``Authorization: Bearer`` when ``WEBSYNTH_SEARCH__AUTH_TOKEN`` is set;
``/healthz``, ``/metrics`` and the docs do not.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI

from common.db import make_engine, session_factory
from common.settings import Settings
from evaluation.api import evaluation_router
from services.http import BodySizeLimitMiddleware, MetricsMiddleware, ServiceMetrics, install_error_handlers
from services.search.api import inspector, jobs, ops, results
from services.search.api.deps import JobCounters, require_token
from services.search.api.errors import install_job_errors
from services.search.api.guard import TokenBeforeBody
from services.search.celery_app import enqueue_job, make_celery, ready_messages
from services.search.job_metrics import JobMetrics
from services.search.jobs import JobService
from services.search.jobs.reconciler import ReconcilerLoop


def create_app(settings: Settings, service: JobService | None = None) -> FastAPI:
    """The API over ``service`` (default: the settings' database and broker)."""
    if service is None:
        sessions = session_factory(make_engine(settings.database_url))
        celery_app, queue = make_celery(settings), settings.search.queue
        service = JobService(
            sessions, settings, enqueue_job(celery_app, queue), lambda: ready_messages(celery_app, queue)
        )
    interval = settings.search.reconcile_interval_s

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        """The reconciler sweeps while the API runs (``services.search.jobs.reconciler``)."""
        loop = ReconcilerLoop(service.reconciler, interval).start() if interval > 0 else None
        app.state.reconciler = loop
        try:
            yield
        finally:
            if loop is not None:
                loop.stop()

    app = FastAPI(
        lifespan=lifespan,
        title="WebSynthesis search",
        version="1",
        description="Submit WebMCTS search jobs, follow their progress, and export the trajectories "
        "they find as SFT data.",
    )
    metrics = ServiceMetrics("search")
    metrics.registry.register(JobMetrics(service.sessions))  # the jobs' progress, read at each scrape
    app.state.settings, app.state.service, app.state.metrics = settings, service, metrics
    app.state.counters = JobCounters(metrics)
    install_error_handlers(app, metrics)
    install_job_errors(app)
    for router in (ops.router, jobs.router, results.router, inspector.router):
        app.include_router(router)
    app.include_router(evaluation_router(service.sessions), dependencies=[Depends(require_token)])
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.search.max_request_bytes)
    app.add_middleware(TokenBeforeBody, token=settings.search.auth_token)  # runs before the body is read
    app.add_middleware(MetricsMiddleware, metrics=metrics, paths=lambda: set(app.openapi()["paths"]))
    return app


def app_from_env() -> FastAPI:
    """The app configured by ``WEBSYNTH_*`` (the uvicorn factory of ``websynth serve search``)."""
    return create_app(Settings())
