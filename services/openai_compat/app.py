"""A local OpenAI-compatible chat-completions server over any ``LLMBackend``.

It lets a CPU user without vLLM point the ``openai`` backend (or any OpenAI client) at a local
checkpoint, and it is the real HTTP server the ``openai`` backend is tested against.

Served: ``POST /v1/chat/completions`` (messages, n, temperature, max_tokens or
max_completion_tokens, seed, stop, structured_outputs as vLLM takes it), ``GET /v1/models``,
``GET /healthz``. Errors use OpenAI's body ``{"error": {"message", "type", "param", "code"}}``:
400 for a malformed or unsupported request (including streaming and the removed ``guided_*``
keys, refused rather than silently ignored), 401 for a wrong key, 404 for an unknown model, 503
when the backend fails. Other unknown fields are ignored, as OpenAI's server does.
"""

from __future__ import annotations

import secrets
import time
import uuid
from typing import Any, Literal

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from common.llm.base import Constraint, LLMBackend, LLMError, LLMRequestError
from common.schemas import Seed
from services.http import BodySizeLimitMiddleware

MAX_N = 64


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


class OpenAIError(Exception):
    """An error answered in OpenAI's error body."""

    def __init__(
        self, status: int, message: str, *, type_: str, param: str | None = None, code: str | None = None
    ):
        super().__init__(message)
        self.status, self.message, self.type, self.param, self.code = status, message, type_, param, code

    def response(self) -> JSONResponse:
        body = {"error": {"message": self.message, "type": self.type, "param": self.param, "code": self.code}}
        return JSONResponse(body, status_code=self.status)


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
        503: "the model backend failed",
    }
    return {status: {"model": ErrorResponse, "description": reasons[status]} for status in statuses}


class OpenAIBodyLimit(BodySizeLimitMiddleware):
    """The services' body limit, answering in OpenAI's error body."""

    def _too_large(self, size: str) -> JSONResponse:
        message = f"request body of {size} bytes exceeds the limit of {self.max_bytes} bytes"
        return OpenAIError(413, message, type_="invalid_request_error", code="request_too_large").response()


def create_app(
    backend: LLMBackend,
    model_name: str | None = None,
    *,
    api_key: str | None = None,
    default_max_tokens: int = 512,
    max_request_bytes: int = 4_000_000,
) -> FastAPI:
    """The FastAPI app serving ``backend`` as ``model_name``; ``api_key`` set requires that bearer key.

    A body over ``max_request_bytes`` is refused before it is read into memory, as the model
    services do.
    """
    served = model_name or backend.model
    app = FastAPI(title="WebSynthesis local OpenAI-compatible server", version="1")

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

    @app.get("/healthz")
    async def healthz() -> dict[str, str]:
        return {"status": "ok", "backend": backend.name, "model": served}

    @app.get("/v1/models", dependencies=[Depends(check_key)], responses=_documented(401))
    async def models() -> dict[str, Any]:
        return {
            "object": "list",
            "data": [{"id": served, "object": "model", "created": 0, "owned_by": "websynth"}],
        }

    @app.post(
        "/v1/chat/completions",
        dependencies=[Depends(check_key)],
        responses=_documented(400, 401, 404, 413, 503),
    )
    async def chat_completions(body: ChatCompletionRequest) -> dict[str, Any]:
        if body.model != served:
            raise OpenAIError(
                404,
                f"The model '{body.model}' does not exist; this server serves '{served}'",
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
        try:
            constraint = (
                Constraint.from_structured_outputs(body.structured_outputs)
                if body.structured_outputs
                else None
            )
            stop = [body.stop] if isinstance(body.stop, str) else body.stop
            generation = await backend.generate(
                [m.model_dump() for m in body.messages],
                n=body.n,
                temperature=body.temperature,
                max_tokens=body.max_completion_tokens or body.max_tokens or default_max_tokens,
                seed=body.seed,
                stop=stop,
                constraint=constraint,
            )
        except LLMRequestError as exc:
            raise invalid(str(exc)) from exc
        except LLMError as exc:
            raise OpenAIError(503, f"the model backend failed: {exc}", type_="server_error") from exc
        return {
            "id": f"chatcmpl-{uuid.uuid4().hex}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": served,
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
    return app
