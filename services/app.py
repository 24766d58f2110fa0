"""The one app factory of the three model services: the routes of a role's verbs over its object.

``create_app("policy", Policy(...), settings)`` serves every verb the table (``services.verbs``)
gives the role, each as ``POST /v1/<verb>`` and ``POST /v1/<verb>/batch`` answered by the role
object's method of that name, plus ``GET /healthz`` and ``GET /metrics``. ``websynth serve ROLE``
runs ``app_from_settings``; ``uvicorn --factory services.app:policy_from_env`` (and
``world_model_from_env``, ``reward_from_env``) does the same from ``WEBSYNTH_*``.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoint annotations built inside
# ``_add_verb`` at runtime, and they refer to the verb's request and response models.

import asyncio
import logging
from contextlib import asynccontextmanager
from functools import partial
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST

from common.llm import build_backend
from common.schemas import ErrorBody, Usage
from common.settings import ServiceSettings, Settings
from services.http import (
    ApiError,
    BodySizeLimitMiddleware,
    MetricsMiddleware,
    ServiceMetrics,
    bearer_auth,
    error_response,
    install_error_handlers,
    item_error,
    unless_client_leaves,
)
from services.policy.role import Policy
from services.reward.role import Reward
from services.roles import RoleError
from services.verbs import ROLES, Verb
from services.world_model.role import WorldModel

log = logging.getLogger(__name__)

ROLE_CLASSES: dict[str, Any] = {"policy": Policy, "world_model": WorldModel, "reward": Reward}

ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "missing or wrong bearer token"},
    413: {"model": ErrorBody, "description": "body or batch too large"},
    422: {
        "model": ErrorBody,
        "description": "the request is invalid (the detail names the field or problem)",
    },
    502: {"model": ErrorBody, "description": "the model's output stayed malformed after retries"},
    503: {"model": ErrorBody, "description": "the model backend could not answer"},
}


def create_app(role: str, obj: Any, settings: ServiceSettings) -> FastAPI:
    """The service of ``role`` over the role object ``obj``; its parse failures count in /metrics."""
    spec = ROLES[role]
    metrics = ServiceMetrics(role)
    obj.observer = metrics.parse_failure
    backend = obj.backend

    @asynccontextmanager
    async def lifespan(_: FastAPI):  # type: ignore[no-untyped-def]
        yield
        await backend.aclose()

    app = FastAPI(
        title=spec.title,
        version="1",
        lifespan=lifespan,
        description=f"WebSynthesis {spec.label} service over the `{backend.name}` backend.",
    )
    install_error_handlers(app, metrics)

    @app.get("/healthz", tags=["ops"], responses={503: {"model": ErrorBody, "description": "not ready"}})
    async def healthz() -> Any:
        """Ready: the process is up and its backend can answer (an OpenAI-compatible server whose
        model is loaded; in-process backends always can). The worker waits on this before a job."""
        probe = getattr(backend, "ready", None)
        problem = await probe() if probe is not None else None
        if problem is not None:
            detail = f"the {spec.label} service is up but its backend cannot answer: {problem}"
            return error_response(503, detail, "not_ready", headers={"Retry-After": "5"})
        return {"status": "ok", "role": role, "backend": backend.name, "model": backend.model}

    @app.get("/healthz/live", tags=["ops"])
    async def live() -> dict[str, str]:
        """Live: the process answers, whatever its backend does (a restart is not needed)."""
        return {"status": "ok", "role": role}

    @app.get("/metrics", tags=["ops"], response_class=Response)
    async def prometheus() -> Response:
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)

    for verb in spec.verbs:
        _add_verb(app, verb, getattr(obj, verb.name), settings, metrics)
    # Added in reverse order of execution: metrics sees everything, including 413s.
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_request_bytes)
    app.add_middleware(MetricsMiddleware, metrics=metrics, paths=lambda: set(app.openapi()["paths"]))
    return app


def _add_verb(
    app: FastAPI, verb: Verb, call: Any, settings: ServiceSettings, metrics: ServiceMetrics
) -> None:
    """The single and the batch route of one verb; a batch fails only the items that fail.

    Both cancel their work when the client disconnects (a worker's call timeout closes the
    connection): the model call behind it is cancelled too, down to the model server, so a call
    the worker gave up on never keeps the model busy."""
    auth = [Depends(bearer_auth(settings.auth_token))]
    request_model: Any = verb.request
    response_model: Any = verb.response
    batch_request: Any = verb.batch_request
    batch_response: Any = verb.batch_response
    item_result: Any = verb.item_result

    async def single(req: request_model, request: Request) -> response_model:
        resp, gone = await unless_client_leaves(request, call(req))
        if gone:
            return left(request)
        metrics.add_usage(resp.usage)
        return resp

    async def batch(req: batch_request, request: Request) -> batch_response:
        if len(req.items) > settings.max_batch:
            raise ApiError(
                413, f"batch of {len(req.items)} items exceeds the limit of {settings.max_batch}", "too_large"
            )
        # concurrently: the backend batches or queues them as it can
        work = asyncio.gather(*(call(item) for item in req.items), return_exceptions=True)
        outcomes, gone = await unless_client_leaves(request, work)
        if gone or outcomes is None:
            return left(request)
        results = []
        usage = Usage()
        for outcome in outcomes:
            if isinstance(outcome, BaseException):
                if not isinstance(outcome, Exception):  # cancellation and the like are not item errors
                    raise outcome
                spent = outcome.usage if isinstance(outcome, RoleError) else None
                if spent is not None:
                    usage = usage + spent
                results.append(item_result(ok=False, error=item_error(outcome, metrics), usage=spent))
            else:
                metrics.add_usage(outcome.usage)
                usage = usage + outcome.usage
                results.append(item_result(ok=True, result=outcome))
        return batch_response(results=results, usage=usage)

    for path, endpoint, model, summary in (
        (verb.path, single, response_model, verb.summary),
        (verb.batch_path, batch, batch_response, f"{verb.summary} (many at once)"),
    ):
        app.add_api_route(
            path,
            endpoint,
            methods=["POST"],
            dependencies=auth,
            summary=summary,
            response_model=model,
            responses=ERROR_RESPONSES,
            tags=[verb.name],
        )


def left(request: Request) -> Response:
    """The answer to a request whose client disconnected (nobody reads it; the log and metrics do)."""
    log.info("%s %s: the client disconnected; its model call was cancelled", request.method, request.url.path)
    return error_response(499, "the client closed the connection; the call was cancelled", "cancelled")


def app_from_settings(role: str, settings: ServiceSettings) -> FastAPI:
    """The service over the backend ``settings.llm`` names (what ``websynth serve ROLE`` runs)."""
    return create_app(role, ROLE_CLASSES[role](build_backend(settings.llm), settings), settings)


def app_from_env(role: str) -> FastAPI:
    """The app configured by ``WEBSYNTH_<ROLE>__*``."""
    return app_from_settings(role, getattr(Settings(), role))


policy_app = partial(create_app, "policy")  # policy_app(Policy(...), settings)
world_model_app = partial(create_app, "world_model")
reward_app = partial(create_app, "reward")
policy_from_env = partial(app_from_env, "policy")
world_model_from_env = partial(app_from_env, "world_model")
reward_from_env = partial(app_from_env, "reward")
