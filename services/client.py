"""The one async HTTP client of the three model services: ``call(verb, request)`` and
``call_batch(verb, requests)`` for any verb of ``services.verbs``, plus ``health()``.

A caller (the search worker) needs to tell apart "my request was wrong" (fix the caller), "the
model misbehaved" (mark the node unexpandable, go on), "the service is down" (retry the job
later) and "the model is slower than the limit" (raise the limit: retrying cannot help); each is
its own ``ServiceError`` subclass carrying the server's ``detail``. A failure the model spent
tokens on carries them (``usage``), so the job's cost counts them.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from typing import Any, Self

import httpx
from pydantic import BaseModel, ValidationError

from common.schemas import ErrorBody, Usage
from services.verbs import ROLES, Verb


class ServiceError(RuntimeError):
    """A model service did not give a usable answer; ``detail`` is the server's reason."""

    def __init__(
        self, detail: str, *, status: int | None = None, kind: str = "error", usage: Usage | None = None
    ) -> None:
        super().__init__(f"{kind} ({status}): {detail}" if status is not None else f"{kind}: {detail}")
        self.detail = detail
        self.status = status
        self.kind = kind
        self.usage = usage or Usage()


class BadRequestError(ServiceError):
    """The service refused the request as invalid (4xx other than 401): the caller must change it."""


class UnauthorizedError(ServiceError):
    """The bearer token was missing or wrong (401)."""


class ModelOutputError(ServiceError):
    """The model's output stayed malformed after the service's retries (502)."""


class ServiceUnavailableError(ServiceError):
    """The service or its backend could not be reached, timed out, or was unavailable (503, 502/504)."""


class ServiceTimeoutError(ServiceError):
    """No answer within a time limit: the client's own (``limit_s`` set: it closed the connection,
    so the service cancels the call) or the service's backend's (a 504 ``timeout``, whose detail
    names the service's setting). Never retried: the same call would take as long again."""

    def __init__(self, detail: str, *, limit_s: float | None = None, status: int | None = None) -> None:
        super().__init__(detail, status=status, kind="timeout")
        self.limit_s = limit_s


class BatchItemError(ServiceError):
    """One item of a batch failed on the server; the other items are unaffected."""


def _error_for(response: httpx.Response) -> ServiceError:
    """The error of a non-2xx answer; a body that is no ``ErrorBody`` came from something in between
    (a proxy's 502 page), so it never counts as the model's fault."""
    try:
        body = ErrorBody.model_validate_json(response.content)
        detail, kind, usage = body.detail, body.kind, body.usage
    except ValidationError:
        detail, kind, usage = response.text[:500] or response.reason_phrase, "http", None
    status = response.status_code
    if kind == "timeout":
        return ServiceTimeoutError(detail, status=status)
    if status == 401:
        cls: type[ServiceError] = UnauthorizedError
    elif status == 502 and kind == "model_output":
        cls = ModelOutputError
    elif status in (502, 503, 504):
        cls = ServiceUnavailableError
    elif 400 <= status < 500:
        cls = BadRequestError
    else:
        cls = ServiceError
    return cls(detail, status=status, kind=kind, usage=usage)


def _item_error(message: str, usage: Usage | None = None) -> ServiceError:
    """Batch item errors read ``<kind>: <detail>`` (see ``services.http.item_error``)."""
    kind, sep, detail = message.partition(": ")
    if not sep:
        return BatchItemError(message, usage=usage)
    if kind == "timeout":
        return ServiceTimeoutError(detail)
    return BatchItemError(detail, kind=kind, usage=usage)


class ServiceClient:
    """One service's base URL, token and connection pool.

    Connection failures and unavailability (503, or a 502/504 from a proxy in between) are retried
    ``retries`` times with exponential backoff; a 502 for malformed model output is not (the server
    already retried the model), nor is a timeout: the client's own closes the connection, which
    cancels the call on the service (and its model call on the model server), and it raises
    ``ServiceTimeoutError`` with the limit, as does the service's 504 ``timeout``. ``timeout`` is the
    per-call limit (the role's ``LLM__TIMEOUT_S``, or the job's ``<role>.timeout_s``).
    """

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        timeout: float = 300.0,
        *,
        retries: int = 2,
        backoff_s: float = 0.5,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.AsyncClient(
            base_url=base_url.rstrip("/"), headers=headers, timeout=timeout, transport=transport
        )
        self._retries = retries
        self._backoff_s = backoff_s
        self.timeout_s = timeout

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *_: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def health(self) -> dict[str, Any]:
        response = await self._send("GET", "/healthz")
        return response.json()

    async def _send(self, method: str, path: str, content: bytes | None = None) -> httpx.Response:
        headers = {"Content-Type": "application/json"} if content is not None else None
        for attempt in range(self._retries + 1):
            last = attempt == self._retries
            try:
                response = await self._http.request(method, path, content=content, headers=headers)
            except httpx.TimeoutException as exc:
                raise ServiceTimeoutError(
                    f"no answer from {self._http.base_url}{path} within {self.timeout_s:g} s "
                    f"({type(exc).__name__}); the connection was closed, which cancels the call",
                    limit_s=self.timeout_s,
                ) from exc
            except httpx.TransportError as exc:
                if last:
                    raise ServiceUnavailableError(
                        f"cannot reach {self._http.base_url}{path}: {exc!r}", kind="unreachable"
                    ) from exc
            else:
                if response.is_success:
                    return response
                error = _error_for(response)
                if not isinstance(error, ServiceUnavailableError) or last:
                    raise error
            await asyncio.sleep(self._backoff_s * 2**attempt)
        raise AssertionError("unreachable")  # the loop always returns or raises on its last attempt

    async def call(self, verb: Verb, payload: BaseModel) -> Any:
        """The verb's response for one request; a failure raises its ``ServiceError``."""
        response = await self._send("POST", verb.path, payload.model_dump_json().encode())
        return verb.response.model_validate_json(response.content)

    async def call_batch(self, verb: Verb, payloads: Sequence[BaseModel]) -> list[Any]:
        """Results in request order; a failed item is a ``BatchItemError`` in its place.

        A failure of the whole request (bad token, batch too large, service down) raises instead,
        since no item got an answer.
        """
        if not payloads:
            return []
        body = json.dumps({"items": [p.model_dump(mode="json") for p in payloads]}).encode()
        response = await self._send("POST", verb.batch_path, body)
        parsed = verb.batch_response.model_validate_json(response.content)
        if len(parsed.results) != len(payloads):
            raise ServiceError(
                f"batch of {len(payloads)} answered with {len(parsed.results)} results", kind="protocol"
            )
        out: list[Any] = []
        for item in parsed.results:
            if item.ok and item.result is not None:
                out.append(item.result)
            else:
                out.append(_item_error(item.error or "the service gave no reason", item.usage))
        return out


class InProcessClient:
    """A role object answering verbs as ``ServiceClient`` does, without HTTP (the embedded path).

    A batch runs its items concurrently and each failure stays in its own slot, as on the server.
    """

    def __init__(self, role: Any) -> None:
        self.role = role

    async def call(self, verb: Verb, payload: BaseModel) -> Any:
        return await getattr(self.role, verb.name)(payload)

    async def call_batch(self, verb: Verb, payloads: Sequence[BaseModel]) -> list[Any]:
        results = await asyncio.gather(*(self.call(verb, p) for p in payloads), return_exceptions=True)
        for r in results:
            if isinstance(r, BaseException) and not isinstance(r, Exception):
                raise r
        return list(results)

    async def health(self) -> dict[str, Any]:
        backend = self.role.backend
        return {"status": "ok", "backend": backend.name, "model": backend.model}

    async def aclose(self) -> None:
        return None


def _role_client(role: str) -> type[ServiceClient]:
    """``ServiceClient`` with a method per verb of ``role`` (``propose(req)``, ``propose_batch(reqs)``
    and so on), made from the verb table: the one client under the role's names."""

    def methods(verb: Verb) -> dict[str, Any]:
        async def one(self: ServiceClient, payload: BaseModel) -> Any:
            return await self.call(verb, payload)

        async def many(self: ServiceClient, payloads: Sequence[BaseModel]) -> list[Any]:
            return await self.call_batch(verb, payloads)

        return {verb.name: one, f"{verb.name}_batch": many}

    namespace: dict[str, Any] = {"__doc__": f"The {ROLES[role].label} service's client."}
    for verb in ROLES[role].verbs:
        namespace.update(methods(verb))
    name = "".join(part.title() for part in role.split("_")) + "Client"
    return type(name, (ServiceClient,), namespace)


PolicyClient = _role_client("policy")
WorldModelClient = _role_client("world_model")
RewardClient = _role_client("reward")
