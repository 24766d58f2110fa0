"""The typed dependencies of the search API's routes (what the FastAPI template's ``api/deps.py`` does).

The app keeps its service, settings and metrics on ``app.state`` (``create_app`` puts them there),
so routes declare what they need as parameters instead of closing over a factory's locals.
"""

# No ``from __future__ import annotations``: FastAPI reads these annotations at runtime.

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from prometheus_client import Counter

from common.settings import Settings
from services.http import ServiceMetrics, check_bearer
from services.search.jobs import JobService

_bearer = HTTPBearer(auto_error=False, description="the search API's WEBSYNTH_SEARCH__AUTH_TOKEN")


def get_service(request: Request) -> JobService:
    return request.app.state.service


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_metrics(request: Request) -> ServiceMetrics:
    return request.app.state.metrics


class JobCounters:
    """The API's own Prometheus series, in its metrics' registry."""

    def __init__(self, metrics: ServiceMetrics) -> None:
        self.submitted = Counter("websynth_jobs_submitted", "Jobs accepted", registry=metrics.registry)
        self.rejected = Counter(
            "websynth_jobs_rejected", "Submissions or configs refused", registry=metrics.registry
        )


def get_counters(request: Request) -> JobCounters:
    return request.app.state.counters


ServiceDep = Annotated[JobService, Depends(get_service)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
MetricsDep = Annotated[ServiceMetrics, Depends(get_metrics)]
CountersDep = Annotated[JobCounters, Depends(get_counters)]


async def require_token(
    settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """``Authorization: Bearer <token>`` on every ``/v1`` route when ``search.auth_token`` is set."""
    check_bearer(settings.search.auth_token, credentials)
