"""The reward service: ``POST /v1/score`` and ``/v1/reflect`` (each with ``/batch``) over ``Reward``.

The rollback reflection lives here because the paper has the same judge model (GPT-4) write it.
Run it with ``websynth serve reward``, or ``uvicorn --factory services.reward.app:app_from_env``.
"""

from __future__ import annotations

from fastapi import FastAPI

from common.llm import build_backend
from common.schemas import ReflectionRequest, ReflectionResponse, RewardRequest, RewardResponse
from common.settings import RewardSettings, Settings
from services.http import ServiceMetrics, add_verb, create_service_app
from services.reward.role import Reward


def create_app(role: Reward, settings: RewardSettings) -> FastAPI:
    """The service over ``role``; the role's parse failures are counted in this app's /metrics."""
    metrics = ServiceMetrics("reward")
    role.observer = metrics.parse_failure
    app = create_service_app(
        role="reward", title="WebSynthesis reward", settings=settings, backend=role.backend, metrics=metrics
    )
    add_verb(
        app,
        verb="score",
        call=role.score,
        request_model=RewardRequest,
        response_model=RewardResponse,
        settings=settings,
        metrics=metrics,
        summary="Score a step 1-5 with the paper's rubric",
    )
    add_verb(
        app,
        verb="reflect",
        call=role.reflect,
        request_model=ReflectionRequest,
        response_model=ReflectionResponse,
        settings=settings,
        metrics=metrics,
        summary="Write the rollback reflection for a failed sibling",
    )
    return app


def create_app_from_settings(settings: RewardSettings) -> FastAPI:
    """The service over the backend ``settings.llm`` names (what ``websynth serve`` runs)."""
    return create_app(Reward(build_backend(settings.llm), settings), settings)


def app_from_env() -> FastAPI:
    """The app configured by ``WEBSYNTH_REWARD__*`` (the uvicorn factory)."""
    return create_app_from_settings(Settings().reward)
