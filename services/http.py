"""What every HTTP app of the project shares: auth, body limit, metrics, error answers.

The model services (``services.app``) and the search API use the same pieces, so a 401, a 413 or
a validation error reads the same everywhere.

Errors: every answer that is not a 2xx carries ``ErrorBody`` (``detail`` says what was wrong,
``kind`` says which class of problem). Bad input of any sort is a 4xx; a model that keeps
misbehaving is a 502 (with the tokens it spent); a backend that cannot be reached is a 503; a
backend that did not answer within its timeout is a 504 ``timeout`` naming the setting that raises
it. A 500 means a bug here.
"""

import asyncio
import contextlib
import logging
import secrets
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from prometheus_client import (
    GC_COLLECTOR,
    PLATFORM_COLLECTOR,
    PROCESS_COLLECTOR,
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
)
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from common.llm import LLMError, LLMRequestError, LLMTimeout
from common.schemas import ErrorBody, Usage
from services.roles import RoleError, RoleInputError

log = logging.getLogger(__name__)
T = TypeVar("T")


class ApiError(Exception):
    """An error answer raised from inside an endpoint or dependency."""

    def __init__(self, status: int, detail: str, kind: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.kind = kind
        self.headers = headers


def error_response(
    status: int, detail: str, kind: str, headers: dict[str, str] | None = None, usage: Usage | None = None
) -> JSONResponse:
    body = ErrorBody(detail=detail, kind=kind, usage=usage).model_dump(exclude_none=True)
    return JSONResponse(body, status_code=status, headers=headers)


# --- a client that leaves -------------------------------------------------------------------------


async def client_gone(request: Request) -> None:
    """Returns when the client disconnects (the body has been read: only ``http.disconnect`` is left)."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return


async def unless_client_leaves(request: Request, work: Awaitable[T]) -> tuple[T | None, bool]:
    """``(result, False)``, or ``(None, True)`` after cancelling ``work`` because the client left.

    The cancelled work is awaited to its end, so whatever it held (a queue place, the model, an
    HTTP request to the model server, which its cancellation closes) is free again when this
    returns. The role services answer every verb this way, so a worker that gives up on a call
    (its timeout) stops the work behind it down to the model server.
    """
    task = asyncio.ensure_future(work)
    watcher = asyncio.ensure_future(client_gone(request))
    try:
        await asyncio.wait({task, watcher}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        if not task.done():  # the client left, or this handler itself is being cancelled
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        watcher.cancel()
    if task.cancelled():
        return None, True
    return task.result(), False


# --- metrics --------------------------------------------------------------------------------------


def service_registry() -> CollectorRegistry:
    """A registry of one app, with the process and Python series every exporter has (``process_*``:
    CPU, memory, open files; ``python_*``: the interpreter, garbage collection).

    A registry per app (not the global default) lets tests run several services in one process and
    read each one's numbers without the others leaking in; the process collectors are stateless
    readers of ``/proc``, so sharing them between registries is what prometheus-client intends.
    """
    registry = CollectorRegistry()
    for collector in (PROCESS_COLLECTOR, PLATFORM_COLLECTOR, GC_COLLECTOR):
        registry.register(collector)
    return registry


class HttpMetrics:
    """``http_requests_total{method,handler,status}`` and ``http_request_duration_seconds{method,
    handler}``: the names and labels of prometheus-fastapi-instrumentator, which the usual FastAPI
    and HTTP dashboards query. Which service answered is the scrape's ``job`` label, not a label
    here. ``handler`` is the matched route's template, so its values are bounded."""

    BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600)

    def __init__(self, registry: CollectorRegistry) -> None:
        self.requests = Counter(
            "http_requests", "HTTP requests answered", ["method", "handler", "status"], registry=registry
        )
        self.duration = Histogram(
            "http_request_duration_seconds",
            "Time to answer one HTTP request",
            ["method", "handler"],
            buckets=self.BUCKETS,
            registry=registry,
        )

    def observe(self, method: str, handler: str, status: int, seconds: float) -> None:
        self.requests.labels(method, handler, str(status)).inc()
        self.duration.labels(method, handler).observe(seconds)


class ServiceMetrics:
    """The Prometheus series of one service: HTTP, process, and the model work by role."""

    def __init__(self, role: str) -> None:
        self.role = role
        self.registry = service_registry()
        self.http = HttpMetrics(self.registry)
        self.prompt_tokens = Counter(
            "websynth_prompt_tokens", "Prompt tokens sent to the model", ["role"], registry=self.registry
        )
        self.completion_tokens = Counter(
            "websynth_completion_tokens", "Completion tokens generated", ["role"], registry=self.registry
        )
        self.model_calls = Counter(
            "websynth_model_calls", "Backend generate calls", ["role"], registry=self.registry
        )
        self.parse_failures = Counter(
            "websynth_parse_failures",
            "Model replies that could not be used, by kind",
            ["role", "kind"],
            registry=self.registry,
        )
        self.errors = Counter(
            "websynth_errors",
            "Requests or batch items that failed, by kind",
            ["role", "kind"],
            registry=self.registry,
        )

    def observe_request(self, method: str, handler: str, status: int, seconds: float) -> None:
        self.http.observe(method, handler, status, seconds)

    def add_usage(self, usage: Usage) -> None:
        self.prompt_tokens.labels(self.role).inc(usage.prompt_tokens)
        self.completion_tokens.labels(self.role).inc(usage.completion_tokens)
        self.model_calls.labels(self.role).inc(usage.calls)

    def parse_failure(self, kind: str) -> None:
        self.parse_failures.labels(self.role, kind).inc()

    def error(self, kind: str) -> None:
        self.errors.labels(self.role, kind).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Counts every answer, including those given before routing (401, 413, 404).

    The handler label is the matched route's path template (``/v1/jobs/{job_id}``); an answer
    given before routing (a 413) is labelled with its path when that is one of ``paths()`` (the
    app's documented paths), else ``other``, so a scanner probing random paths cannot blow up the
    label set.
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics, paths: Callable[[], set[str]]) -> None:
        self.app = app
        self.metrics = metrics
        self.paths = paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_and_record(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_record)
        finally:
            endpoint = getattr(scope.get("route"), "path", None)  # set by the router on a match
            if endpoint is None:
                endpoint = scope["path"] if scope["path"] in self.paths() else "other"
            self.metrics.observe_request(scope["method"], endpoint, status, time.perf_counter() - started)


# --- request body limit ---------------------------------------------------------------------------


class BodySizeLimitMiddleware:
    """Refuses bodies over ``max_bytes`` with a 413 before the app parses a byte of them.

    A declared ``Content-Length`` over the limit is refused at once; a chunked body is counted as
    it arrives, so a client cannot get around the limit by not declaring a length.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def _too_large(self, size: str) -> JSONResponse:
        return error_response(
            413, f"request body of {size} bytes exceeds the limit of {self.max_bytes} bytes", "too_large"
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._too_large(declared.decode())(scope, receive, send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._too_large(f"more than {self.max_bytes}")(scope, receive, send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


# --- auth -----------------------------------------------------------------------------------------


def check_bearer(token: str | None, credentials: HTTPAuthorizationCredentials | None) -> None:
    """Refuse a request without ``Authorization: Bearer <token>`` when a token is configured."""
    if token is None:
        return
    challenge = {"WWW-Authenticate": "Bearer"}
    if credentials is None:
        raise ApiError(
            401, "missing bearer token: send 'Authorization: Bearer <token>'", "unauthorized", challenge
        )
    if not secrets.compare_digest(credentials.credentials.encode(), token.encode()):
        raise ApiError(401, "invalid bearer token", "unauthorized", challenge)


def bearer_auth(token: str | None) -> Callable[..., Awaitable[None]]:
    """A dependency that requires ``Authorization: Bearer <token>`` when a token is configured."""
    scheme = HTTPBearer(auto_error=False, description="the service's WEBSYNTH_<ROLE>__AUTH_TOKEN")

    async def check(credentials: HTTPAuthorizationCredentials | None = Depends(scheme)) -> None:
        check_bearer(token, credentials)

    return check


# --- error answers --------------------------------------------------------------------------------


def describe_validation(exc: RequestValidationError) -> str:
    """One line per problem, each naming the field path, e.g. ``items.0.action: Field required``."""
    problems = []
    for err in exc.errors():
        loc = [str(part) for part in err.get("loc", ()) if part != "body"]
        where = ".".join(loc) or "body"
        if err.get("type") == "json_invalid":
            problems.append(f"body is not valid JSON ({err.get('ctx', {}).get('error', err.get('msg'))})")
        elif not loc and err.get("type") in ("model_attributes_type", "missing"):
            problems.append("the body must be a JSON object sent with Content-Type: application/json")
        else:
            problems.append(f"{where}: {err.get('msg')}")
    return "; ".join(problems) or "invalid request"


def unreadable(cause: BaseException) -> str:
    """Why a body that ``json.loads`` raised on (other than a syntax error) could not be read."""
    if isinstance(cause, RecursionError):
        return "nested too deeply"
    return str(cause) or type(cause).__name__


def install_error_handlers(app: FastAPI, metrics: ServiceMetrics) -> None:
    """Map every failure to an ``ErrorBody`` answer with the right status."""

    @app.exception_handler(RequestValidationError)
    async def on_validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        metrics.error("validation")
        return error_response(422, describe_validation(exc), "validation")

    @app.exception_handler(ApiError)
    async def on_api_error(_: Request, exc: ApiError) -> JSONResponse:
        metrics.error(exc.kind)
        return error_response(exc.status, exc.detail, exc.kind, exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def on_http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400 and exc.__cause__ is not None:
            # FastAPI's "error parsing the body": JSON Python cannot read (nesting past the
            # recursion limit, an integer of thousands of digits). Invalid JSON like any other.
            metrics.error("validation")
            return error_response(422, f"body is not valid JSON ({unreadable(exc.__cause__)})", "validation")
        return error_response(exc.status_code, str(exc.detail), "http", exc.headers)

    @app.exception_handler(RoleInputError)
    async def on_bad_input(_: Request, exc: RoleInputError) -> JSONResponse:
        metrics.error("invalid_input")
        return error_response(422, str(exc), "invalid_input")

    @app.exception_handler(RoleError)
    async def on_role_error(_: Request, exc: RoleError) -> JSONResponse:
        metrics.error("model_output")
        metrics.add_usage(exc.usage)
        return error_response(502, str(exc), "model_output", usage=exc.usage)

    @app.exception_handler(LLMTimeout)
    async def on_timeout(_: Request, exc: LLMTimeout) -> JSONResponse:
        metrics.error("timeout")
        return error_response(504, timeout_detail(exc, metrics.role), "timeout")

    @app.exception_handler(LLMRequestError)
    async def on_unservable(_: Request, exc: LLMRequestError) -> JSONResponse:
        metrics.error("unservable")
        return error_response(422, f"the model backend cannot serve this request: {exc}", "unservable")

    @app.exception_handler(LLMError)
    async def on_backend_error(_: Request, exc: LLMError) -> JSONResponse:
        metrics.error("backend_unavailable")
        return error_response(503, f"model backend failed: {exc}", "backend_unavailable")

    @app.exception_handler(Exception)
    async def on_bug(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error")
        metrics.error("internal")
        return error_response(500, f"internal error ({type(exc).__name__})", "internal")


def item_error(exc: BaseException, metrics: ServiceMetrics) -> str:
    """The ``error`` of a failed batch item, prefixed with the kind its single call would report."""
    if isinstance(exc, RoleInputError):
        kind = "invalid_input"
    elif isinstance(exc, RoleError):
        kind = "model_output"
        metrics.add_usage(exc.usage)
    elif isinstance(exc, LLMRequestError):
        kind = "unservable"
    elif isinstance(exc, LLMTimeout):
        metrics.error("timeout")
        return f"timeout: {timeout_detail(exc, metrics.role)}"
    elif isinstance(exc, LLMError):
        kind = "backend_unavailable"
    else:
        log.error("unhandled error in a batch item", exc_info=exc)
        kind = "internal"
    metrics.error(kind)
    return f"{kind}: {exc}"


def timeout_detail(exc: LLMTimeout, role: str) -> str:
    """A backend timeout as the service reports it: the limit, and the setting that raises it."""
    return (
        f"the model backend did not answer within {exc.limit_s:g} s ({exc}); raise "
        f"WEBSYNTH_{role.upper()}__LLM__TIMEOUT_S on the {role.replace('_', ' ')} service"
    )
