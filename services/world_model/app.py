"""The world-model service: ``POST /v1/predict`` and ``/v1/predict/batch`` over ``WorldModel``.

Run it with ``websynth serve world-model``, or ``uvicorn --factory services.world_model.app:app_from_env``.
"""

from __future__ import annotations

from fastapi import FastAPI

from common.llm import build_backend
from common.schemas import WorldModelRequest, WorldModelResponse
from common.settings import Settings, WorldModelSettings
from services.http import ServiceMetrics, add_verb, create_service_app
from services.world_model.role import WorldModel


def create_app(role: WorldModel, settings: WorldModelSettings) -> FastAPI:
    """The service over ``role``; the role's parse failures are counted in this app's /metrics."""
    metrics = ServiceMetrics("world_model")
    role.observer = metrics.parse_failure
    app = create_service_app(
        role="world_model",
        title="WebSynthesis world model",
        settings=settings,
        backend=role.backend,
        metrics=metrics,
    )
    add_verb(
        app,
        verb="predict",
        call=role.predict,
        request_model=WorldModelRequest,
        response_model=WorldModelResponse,
        settings=settings,
        metrics=metrics,
        summary="Predict the next page and its URL",
    )
    return app


def create_app_from_settings(settings: WorldModelSettings) -> FastAPI:
    """The service over the backend ``settings.llm`` names (what ``websynth serve`` runs)."""
    return create_app(WorldModel(build_backend(settings.llm), settings), settings)


def app_from_env() -> FastAPI:
    """The app configured by ``WEBSYNTH_WORLD_MODEL__*`` (the uvicorn factory)."""
    return create_app_from_settings(Settings().world_model)
