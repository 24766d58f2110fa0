"""The ``openai`` backend: any OpenAI-compatible chat-completions server over HTTP.

It uses ``httpx.AsyncClient`` directly rather than the official ``openai`` client: the request
carries vLLM's ``structured_outputs`` field as a plain body key, retries follow one explicit policy,
and the core install stays free of the ``openai`` package.

Retry policy: 429, any 5xx and connection errors are retried up to ``max_retries`` extra times
with exponential backoff (``backoff_s * 2**attempt``, capped at ``max_backoff_s``; a numeric
``Retry-After`` header is honoured within the same cap). Any other 4xx is the caller's fault and
raises ``LLMRequestError`` at once with the server's message. A timeout is never retried: it raises
``LLMTimeout`` with the limit. The timed-out request's connection is closed, which makes a serving
engine (vLLM, ``websynth serve openai``) cancel it; re-sending it would start the same slow work
again while the server may still be busy with the first copy (issue 12).

Constraints are sent as ``structured_outputs`` ({"regex"}, {"choice"} or {"json"}), the only form
current vLLM reads; the removed ``guided_*`` keys would be ignored silently and leave the output
unconstrained.

``continue_final_message`` is sent as vLLM's chat API takes it (``continue_final_message: true,
add_generation_prompt: false``; the reply is the continuation only); a server that does not know
the fields answers 4xx, i.e. ``LLMRequestError``.

Token usage comes from the response's ``usage``. The server reports only the total completion
tokens, so per-completion counts are apportioned by text length and always sum to that total.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx

from common.llm.base import (
    Completion,
    Constraint,
    Generation,
    LLMError,
    LLMRequestError,
    LLMTimeout,
    Message,
    check_request,
)


class OpenAIBackend:
    name = "openai"
    accepts_images = True  # image parts go to the server as sent; the model behind it must take them

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        api_key: str = "EMPTY",
        timeout_s: float = 120.0,
        max_retries: int = 3,
        backoff_s: float = 0.5,
        max_backoff_s: float = 8.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self.model = model
        self.timeout_s = timeout_s
        self.base_url = base_url.rstrip("/")
        self.max_retries = max_retries
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self._client = httpx.AsyncClient(
            base_url=self.base_url,
            timeout=timeout_s,
            headers={"Authorization": f"Bearer {api_key}"},
            transport=transport,
        )

    def build_body(
        self,
        messages: list[Message],
        *,
        n: int,
        temperature: float,
        max_tokens: int,
        seed: int | None,
        stop: list[str] | None,
        constraint: Constraint | None,
        continue_final_message: bool = False,
    ) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": self.model,
            # content goes as given: a string, or a list of text and image_url parts
            "messages": [{"role": m["role"], "content": m["content"]} for m in messages],
            "n": n,
            "temperature": temperature,
            "max_tokens": max_tokens,
        }
        if seed is not None:
            body["seed"] = seed
        if stop:
            body["stop"] = list(stop)
        if constraint is not None:
            body["structured_outputs"] = constraint.to_structured_outputs()
        if continue_final_message:  # vLLM's chat extras; a server without them refuses (a 4xx)
            body.update(continue_final_message=True, add_generation_prompt=False)
        return body

    async def generate(
        self,
        messages: list[Message],
        *,
        n: int = 1,
        temperature: float = 1.0,
        max_tokens: int = 512,
        seed: int | None = None,
        stop: list[str] | None = None,
        constraint: Constraint | None = None,
        continue_final_message: bool = False,
    ) -> Generation:
        check_request(messages, n, temperature, max_tokens, continue_final_message)
        body = self.build_body(
            messages,
            n=n,
            temperature=temperature,
            max_tokens=max_tokens,
            seed=seed,
            stop=stop,
            constraint=constraint,
            continue_final_message=continue_final_message,
        )
        start = time.perf_counter()
        data = await self._post_with_retries("/chat/completions", body)
        generation = parse_chat_response(data, fallback_model=self.model)
        generation.latency_s = time.perf_counter() - start
        return generation

    async def _post_with_retries(self, path: str, body: dict[str, Any]) -> dict[str, Any]:
        url = f"{self.base_url}{path}"
        last_problem = "no attempt made"
        for attempt in range(self.max_retries + 1):
            retry_after: float | None = None
            try:
                response = await self._client.post(path, json=body)
            except httpx.TimeoutException as exc:
                raise LLMTimeout(
                    f"POST {url}: no answer within {self.timeout_s:g} s ({type(exc).__name__}; the "
                    "connection was closed, so the server cancels the request)",
                    self.timeout_s,
                ) from exc
            except httpx.TransportError as exc:
                last_problem = f"connection failed ({type(exc).__name__}: {exc})"
            else:
                if response.status_code < 400:
                    try:
                        return response.json()
                    except ValueError as exc:
                        raise LLMError(f"POST {url}: response is not JSON: {response.text[:200]!r}") from exc
                message = _error_message(response)
                if response.status_code in (401, 403):  # the key is wrong, not the request: a setting to fix
                    raise LLMError(
                        f"POST {url} was refused with HTTP {response.status_code}: {message} "
                        "(set this role's LLM__API_KEY to the server's key)"
                    )
                if not _retryable(response.status_code):
                    raise LLMRequestError(
                        f"POST {url} was refused with HTTP {response.status_code}: {message}"
                    )
                last_problem = f"HTTP {response.status_code}: {message}"
                retry_after = _retry_after(response)
            if attempt < self.max_retries:
                delay = min(self.backoff_s * 2**attempt, self.max_backoff_s)
                if retry_after is not None:
                    delay = min(max(delay, retry_after), self.max_backoff_s)
                await asyncio.sleep(delay)
        raise LLMError(f"POST {url} failed after {self.max_retries + 1} attempts; last: {last_problem}")

    async def ready(self) -> str | None:
        """None when the server answers ``GET /models`` (its model is loaded), else why not; the
        role services' readiness (``/healthz``). Short: a health check must not hang."""
        try:
            response = await self._client.get("/models", timeout=5.0)
        except httpx.HTTPError as exc:
            return f"the model server at {self.base_url} does not answer ({type(exc).__name__}: {exc})"
        if response.status_code >= 400:
            status, why = response.status_code, _error_message(response)
            return f"the model server at {self.base_url} answers GET /models with HTTP {status}: {why}"
        return None

    async def aclose(self) -> None:
        await self._client.aclose()


def parse_chat_response(data: Any, fallback_model: str) -> Generation:
    """Read an OpenAI chat-completions body; a malformed one is an ``LLMError``, not a KeyError."""
    try:
        choices = sorted(data["choices"], key=lambda c: c.get("index", 0))
        texts = [c["message"].get("content") or "" for c in choices]
        reasons = [c.get("finish_reason") or "stop" for c in choices]
        usage = data["usage"]
        prompt_tokens = int(usage["prompt_tokens"])
        completion_tokens = int(usage["completion_tokens"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise LLMError(f"malformed chat-completions response ({exc!r}): {str(data)[:300]}") from exc
    counts = apportion(completion_tokens, [len(t) for t in texts])
    return Generation(
        completions=[Completion(t, r, c) for t, r, c in zip(texts, reasons, counts, strict=True)],
        prompt_tokens=prompt_tokens,
        completion_tokens=completion_tokens,
        latency_s=0.0,
        model=str(data.get("model") or fallback_model),
    )


def apportion(total: int, weights: list[int]) -> list[int]:
    """Split ``total`` into integer parts proportional to ``weights`` that sum exactly to ``total``."""
    if not weights:
        return []
    weight_sum = sum(weights)
    if weight_sum == 0:
        weights, weight_sum = [1] * len(weights), len(weights)
    shares = [total * w / weight_sum for w in weights]
    parts = [int(s) for s in shares]
    by_remainder = sorted(range(len(shares)), key=lambda i: shares[i] - parts[i], reverse=True)
    for i in by_remainder[: total - sum(parts)]:
        parts[i] += 1
    return parts


def _retryable(status: int) -> bool:
    return status == 429 or status >= 500


def _error_message(response: httpx.Response) -> str:
    try:
        error = response.json().get("error")
        if isinstance(error, dict) and error.get("message"):
            return str(error["message"])
        if error:
            return str(error)
    except (ValueError, AttributeError):
        pass
    return response.text[:300] or response.reason_phrase


def _retry_after(response: httpx.Response) -> float | None:
    try:
        return float(response.headers["retry-after"])
    except (KeyError, ValueError):
        return None
