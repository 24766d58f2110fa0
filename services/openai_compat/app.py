"""A local OpenAI-compatible chat-completions server over any ``LLMBackend``.

It lets a CPU user without vLLM point the ``openai`` backend (or any OpenAI client) at a local
checkpoint, and it is the real HTTP server the ``openai`` backend is tested against. It behaves
like a small serving engine, because a slow CPU model makes every weakness of the path visible:

- A request whose client disconnects (or times out, which closes the connection) is cancelled:
  the handler watches the connection while the model works and cancels the generation, which
  the transformers backend stops within one decoding step. A queued request just leaves the queue.
- A bounded queue (``max_concurrency`` generating, ``max_queue`` waiting): a request beyond that
  is answered 503 with ``Retry-After`` at once, in OpenAI's error body.
- ``GET /health`` is ready (200) only once the model is loaded (503 ``loading`` before);
  ``GET /health/live`` says the process is up; ``GET /healthz`` is the readiness answer in the
  shape the model services use. ``GET /metrics``: Prometheus (see ``metrics.py``).
- It logs each request's tokens and times, and what it loaded.

Served: ``POST /v1/chat/completions`` (messages, n, temperature, max_tokens or
max_completion_tokens, seed, stop, structured_outputs as vLLM takes it, and vLLM's
``add_generation_prompt`` / ``continue_final_message`` pair), ``GET /v1/models``. Errors use
OpenAI's body ``{"error": {"message", "type", "param", "code"}}``: 400 for a malformed or
unsupported request (including streaming and the removed ``guided_*`` keys, refused rather than
silently ignored), 401 for a wrong key, 404 for an unknown model, 503 when the queue is full, the
model is still loading or the backend fails. Other unknown fields are ignored, as OpenAI's server
does.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import secrets
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable, Sequence
from typing import Any, Literal, TypeVar

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from common.llm.base import Constraint, Generation, LLMBackend, LLMError, LLMRequestError
from common.schemas import Seed
from services.http import BodySizeLimitMiddleware, MetricsMiddleware, unless_client_leaves
from services.openai_compat.admission import Admission, QueueFull
from services.openai_compat.metrics import ServerMetrics

log = logging.getLogger(__name__)

MAX_N = 64
CLIENT_CLOSED = 499  # nginx's "client closed request": nobody reads it, the logs and metrics do
T = TypeVar("T")


class ChatMessage(BaseModel):
    role: Literal["system", "user", "assistant"]
    content: str


class ChatCompletionRequest(BaseModel):
    model_config = ConfigDict(extra="allow")

    model: str
    messages: list[ChatMessage] = Field(min_length=1)
    n: int = Field(1, ge=1, le=MAX_N)
    temperature: float = Field(1.0, ge=0.0, le=2.0)
    max_tokens: int | None = Field(None, ge=1)
    max_completion_tokens: int | None = Field(None, ge=1)
    seed: Seed | None = None
    stop: str | list[str] | None = None
    structured_outputs: dict[str, Any] | None = None
    stream: bool = False
    # vLLM's chat extras: continue the last (assistant) message instead of opening a new turn
    add_generation_prompt: bool = True
    continue_final_message: bool = False


class OpenAIError(Exception):
    """An error answered in OpenAI's error body."""

    def __init__(
        self,
        status: int,
        message: str,
        *,
        type_: str,
        param: str | None = None,
        code: str | None = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(message)
        self.status, self.message, self.type, self.param, self.code = status, message, type_, param, code
        self.headers = headers

    def response(self) -> JSONResponse:
        body = {"error": {"message": self.message, "type": self.type, "param": self.param, "code": self.code}}
        return JSONResponse(body, status_code=self.status, headers=self.headers)


def invalid(message: str, param: str | None = None) -> OpenAIError:
    return OpenAIError(400, message, type_="invalid_request_error", param=param)


class ErrorDetail(BaseModel):
    message: str
    type: str
    param: str | None = None
    code: str | None = None


class ErrorResponse(BaseModel):
    """OpenAI's error body, documented so clients and schema checks know every non-2xx answer."""

    error: ErrorDetail


def _documented(*statuses: int) -> dict[int | str, dict[str, Any]]:
    reasons = {
        400: "malformed or unsupported request (the message names the parameter)",
        401: "invalid or missing API key",
        404: "unknown model",
        413: "request body too large",
        503: "the queue is full or the model is still loading (both with Retry-After), "
        "or the model backend failed",
    }
    return {status: {"model": ErrorResponse, "description": reasons[status]} for status in statuses}


class OpenAIBodyLimit(BodySizeLimitMiddleware):
    """The services' body limit, answering in OpenAI's error body."""

    def _too_large(self, size: str) -> JSONResponse:
        message = f"request body of {size} bytes exceeds the limit of {self.max_bytes} bytes"
        return OpenAIError(413, message, type_="invalid_request_error", code="request_too_large").response()


class ModelState:
    """The backend being served, or why there is none: still loading, or the load failed."""

    def __init__(self, backend: LLMBackend | None) -> None:
        self.backend = backend
        self.error: str | None = None
        self.since = time.monotonic()

    @property
    def status(self) -> str:
        return "ready" if self.backend is not None else "failed" if self.error else "loading"

    def require(self) -> LLMBackend:
        if self.backend is not None:
            return self.backend
        if self.error is not None:
            raise OpenAIError(503, f"the model failed to load: {self.error}", type_="server_error")
        waited = time.monotonic() - self.since
        raise OpenAIError(
            503,
            f"the model is still loading ({waited:.0f} s so far); retry when GET /health answers 200",
            type_="server_error",
            code="model_loading",
            headers={"Retry-After": "5"},
        )


def _supports_continuation(backend: LLMBackend) -> bool:
    try:
        return "continue_final_message" in inspect.signature(backend.generate).parameters
    except (TypeError, ValueError):
        return False


def create_app(
    backend: LLMBackend | None = None,
    model_name: str | None = None,
    *,
    load: Callable[[], LLMBackend] | None = None,
    on_load_failure: Callable[[BaseException], None] | None = None,
    aliases: Sequence[str] = (),
    api_key: str | None = None,
    default_max_tokens: int = 512,
    max_request_bytes: int = 4_000_000,
    max_concurrency: int = 1,
    max_queue: int = 8,
) -> FastAPI:
    """The FastAPI app serving ``backend`` as ``model_name`` (and each of ``aliases``).

    Give either a ready ``backend`` or ``load``, a function that builds one: it runs in a thread
    when the app starts, so the server is live (and says it is loading) while the weights load;
    a load that raises is logged and handed to ``on_load_failure`` (``serve`` stops the server).
    ``api_key`` set requires that bearer key. A body over ``max_request_bytes`` is refused before
    it is read into memory, as the model services do.
    """
    if (backend is None) == (load is None):
        raise ValueError("give exactly one of backend and load")
    served = model_name or (backend.model if backend is not None else None)
    if not served:
        raise ValueError("a model loaded in the background needs its model_name up front")
    names = list(dict.fromkeys([served, *aliases]))
    state = ModelState(backend)
    admission = Admission(max_concurrency, max_queue)
    metrics = ServerMetrics(admission, lambda: state.backend)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if load is not None:
            _start_loading(load, state, asyncio.get_running_loop(), on_load_failure)
        yield

    app = FastAPI(title="WebSynthesis local OpenAI-compatible server", version="1", lifespan=lifespan)

    @app.exception_handler(OpenAIError)
    async def _openai_error(request: Request, exc: OpenAIError) -> JSONResponse:
        return exc.response()

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {"loc": (), "msg": "invalid request"}
        param = ".".join(str(p) for p in first.get("loc", ()) if p != "body") or None
        return invalid(f"{param or 'body'}: {first.get('msg')}", param).response()

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = "invalid_request_error" if exc.status_code < 500 else "server_error"
        return OpenAIError(exc.status_code, str(exc.detail), type_=kind).response()

    def check_key(request: Request) -> None:
        """Runs before the body is validated, so a caller without the key learns nothing else."""
        given = request.headers.get("authorization", "")
        if api_key is not None and not secrets.compare_digest(given.encode(), f"Bearer {api_key}".encode()):
            raise OpenAIError(
                401, "invalid or missing API key", type_="authentication_error", code="invalid_api_key"
            )

    def health_body() -> dict[str, Any]:
        body: dict[str, Any] = {"status": state.status, "model": served}
        if state.backend is not None:
            body["backend"] = state.backend.name
            body["loaded"] = getattr(state.backend, "info", None)
        if state.error is not None:
            body["error"] = state.error
        body["queue"] = {
            "running": admission.running,
            "waiting": admission.waiting,
            "max_concurrency": max_concurrency,
            "max_queue": max_queue,
        }
        return body

    @app.get("/health", tags=["ops"])
    async def health() -> JSONResponse:
        """Ready: 200 once the model is loaded and can answer; 503 while it loads or if it failed."""
        return JSONResponse(health_body(), status_code=200 if state.backend is not None else 503)

    @app.get("/health/live", tags=["ops"])
    async def live() -> dict[str, str]:
        """The process is up and answering HTTP, whether or not the model is loaded yet."""
        return {"status": "live", "model_status": state.status}

    @app.get("/healthz", tags=["ops"])
    async def healthz() -> JSONResponse:
        """Readiness in the model services' shape: ``{"status": "ok", "backend", "model"}`` when ready."""
        if state.backend is None:
            return JSONResponse({"status": state.status, "model": served}, status_code=503)
        return JSONResponse({"status": "ok", "backend": state.backend.name, "model": served})

    @app.get("/metrics", tags=["ops"], response_class=Response)
    async def prometheus() -> Response:
        return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)

    @app.get("/v1/models", dependencies=[Depends(check_key)], responses=_documented(401, 503))
    async def models() -> dict[str, Any]:
        state.require()  # as vLLM: no model list before the model is there
        return {
            "object": "list",
            "data": [{"id": name, "object": "model", "created": 0, "owned_by": "websynth"} for name in names],
        }

    @app.post(
        "/v1/chat/completions",
        dependencies=[Depends(check_key)],
        responses=_documented(400, 401, 404, 413, 503),
    )
    async def chat_completions(body: ChatCompletionRequest, request: Request) -> Any:
        if body.model not in names:
            raise OpenAIError(
                404,
                f"The model '{body.model}' does not exist; this server serves {', '.join(map(repr, names))}",
                type_="invalid_request_error",
                param="model",
                code="model_not_found",
            )
        if body.stream:
            raise invalid("streaming is not supported by this server; send stream=false", "stream")
        removed = sorted(k for k in body.model_extra or {} if k.startswith("guided_"))
        if removed:
            raise invalid(
                f"{removed} were removed from vLLM's API; send structured_outputs instead", removed[0]
            )
        _check_continuation(body)
        try:
            constraint = (
                Constraint.from_structured_outputs(body.structured_outputs)
                if body.structured_outputs
                else None
            )
        except LLMRequestError as exc:
            raise invalid(str(exc)) from exc
        try:
            model = state.require()
        except OpenAIError:
            metrics.rejected.labels("loading").inc()
            raise
        if body.continue_final_message and not _supports_continuation(model):
            raise invalid(
                f"the {model.name} backend cannot continue a message", "continue_final_message"
            )
        request_id = f"chatcmpl-{uuid.uuid4().hex}"
        received = time.perf_counter()
        progress: dict[str, float] = {}

        async def answer() -> Generation:
            async with admission.slot() as waited:
                progress["queued_s"] = waited
                metrics.queue_wait.observe(waited)
                return await model.generate(
                    [m.model_dump() for m in body.messages],
                    n=body.n,
                    temperature=body.temperature,
                    max_tokens=body.max_completion_tokens or body.max_tokens or default_max_tokens,
                    seed=body.seed,
                    stop=[body.stop] if isinstance(body.stop, str) else body.stop,
                    constraint=constraint,
                    **({"continue_final_message": True} if body.continue_final_message else {}),
                )

        try:
            generation, gone = await unless_client_leaves(request, answer())
        except QueueFull as exc:
            metrics.rejected.labels("queue_full").inc()
            log.warning("%s: refused, %s (Retry-After %d s)", request_id, exc, exc.retry_after_s)
            raise OpenAIError(
                503,
                f"{exc}; retry after {exc.retry_after_s} s",
                type_="server_error",
                code="queue_full",
                headers={"Retry-After": str(exc.retry_after_s)},
            ) from exc
        except LLMRequestError as exc:
            raise invalid(str(exc)) from exc
        except LLMError as exc:
            log.warning("%s: the backend failed: %s", request_id, exc)
            raise OpenAIError(503, f"the model backend failed: {exc}", type_="server_error") from exc
        took = time.perf_counter() - received
        if gone or generation is None:
            stage = "generating" if "queued_s" in progress else "queued"
            metrics.cancelled.labels("client_disconnected", stage).inc()
            log.info("%s: client disconnected after %.2f s while %s; cancelled", request_id, took, stage)
            return Response(status_code=CLIENT_CLOSED)
        metrics.prompt_tokens.inc(generation.prompt_tokens)
        metrics.completion_tokens.inc(generation.completion_tokens)
        log.info(
            "%s: n=%d, %d prompt + %d completion tokens, queued %.2f s, generated in %.2f s (%.1f tokens/s), "
            "finish %s",
            request_id,
            body.n,
            generation.prompt_tokens,
            generation.completion_tokens,
            progress.get("queued_s", 0.0),
            generation.latency_s,
            generation.completion_tokens / generation.latency_s if generation.latency_s > 0 else 0.0,
            ",".join(sorted({c.finish_reason for c in generation.completions})),
        )
        return {
            "id": request_id,
            "object": "chat.completion",
            "created": int(time.time()),
            "model": body.model,
            "choices": [
                {
                    "index": i,
                    "message": {"role": "assistant", "content": c.text},
                    "finish_reason": c.finish_reason,
                    "logprobs": None,
                }
                for i, c in enumerate(generation.completions)
            ],
            "usage": {
                "prompt_tokens": generation.prompt_tokens,
                "completion_tokens": generation.completion_tokens,
                "total_tokens": generation.prompt_tokens + generation.completion_tokens,
            },
        }

    app.add_middleware(OpenAIBodyLimit, max_bytes=max_request_bytes)
    routes = {"/v1/chat/completions", "/v1/models", "/health", "/health/live", "/healthz", "/metrics"}
    app.add_middleware(MetricsMiddleware, metrics=metrics, paths=lambda: routes)
    return app


def _check_continuation(body: ChatCompletionRequest) -> None:
    """vLLM's two flags, in the combinations that mean something; the others are a 400."""
    if body.continue_final_message and body.add_generation_prompt:
        raise invalid(
            "continue_final_message=true continues the last message, so it needs "
            "add_generation_prompt=false (a new assistant turn would not continue it)",
            "add_generation_prompt",
        )
    if not body.continue_final_message and not body.add_generation_prompt:
        raise invalid(
            "add_generation_prompt=false is only served with continue_final_message=true "
            "(a prompt without an assistant turn is not a chat completion)",
            "add_generation_prompt",
        )
    if body.continue_final_message and body.messages[-1].role != "assistant":
        raise invalid(
            "continue_final_message=true needs an assistant message last: the text to continue",
            "messages",
        )


def _start_loading(
    load: Callable[[], LLMBackend],
    state: ModelState,
    loop: asyncio.AbstractEventLoop,
    on_failure: Callable[[BaseException], None] | None,
) -> None:
    """Load in a daemon thread (an interrupted server must not wait for the weights) and report back."""

    def loaded(backend: LLMBackend) -> None:
        state.backend = backend
        log.info("model %s ready after %.1f s", backend.model, time.monotonic() - state.since)

    def failed(exc: BaseException) -> None:
        state.error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, LLMError) else str(exc)
        log.error("the model failed to load: %s", state.error)
        if on_failure is not None:
            on_failure(exc)

    def run() -> None:
        try:
            backend = load()
        except Exception as exc:  # any failure is reported; none may die silently with the thread
            report: Callable[..., None] = failed
            result: Any = exc
        else:
            report, result = loaded, backend
        with contextlib.suppress(RuntimeError):  # the loop is gone: the server was stopped meanwhile
            loop.call_soon_threadsafe(report, result)

    threading.Thread(target=run, name="model-load", daemon=True).start()
