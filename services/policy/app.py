"""The policy service: ``POST /v1/propose`` and ``/v1/propose/batch`` over ``Policy``.

Run it with ``websynth serve policy``, or ``uvicorn --factory services.policy.app:app_from_env``.
"""

from __future__ import annotations

from fastapi import FastAPI

from common.llm import build_backend
from common.schemas import PolicyRequest, PolicyResponse
from common.settings import PolicySettings, Settings
from services.http import ServiceMetrics, add_verb, create_service_app
from services.policy.role import Policy


def create_app(role: Policy, settings: PolicySettings) -> FastAPI:
    """The service over ``role``; the role's parse failures are counted in this app's /metrics."""
    metrics = ServiceMetrics("policy")
    role.observer = metrics.parse_failure
    app = create_service_app(
        role="policy", title="WebSynthesis policy", settings=settings, backend=role.backend, metrics=metrics
    )
    add_verb(
        app,
        verb="propose",
        call=role.propose,
        request_model=PolicyRequest,
        response_model=PolicyResponse,
        settings=settings,
        metrics=metrics,
        summary="Propose distinct valid candidate actions",
    )
    return app


def create_app_from_settings(settings: PolicySettings) -> FastAPI:
    """The service over the backend ``settings.llm`` names (what ``websynth serve`` runs)."""
    return create_app(Policy(build_backend(settings.llm), settings), settings)


def app_from_env() -> FastAPI:
    """The app configured by ``WEBSYNTH_POLICY__*`` (the uvicorn factory)."""
    return create_app_from_settings(Settings().policy)
