"""An ASGI wrapper that records chat-completion request bodies and injects server faults."""

from __future__ import annotations

import asyncio
import json
from typing import Any


class FaultInjectingApp:
    """Wraps a real app: the first ``fail_first`` chat requests get ``status``; each waits ``delay_s``."""

    def __init__(
        self,
        app: Any,
        *,
        fail_first: int = 0,
        status: int = 503,
        headers: dict[str, str] | None = None,
        delay_s: float = 0.0,
    ) -> None:
        self.app = app
        self.fail_first = fail_first
        self.status = status
        self.headers = headers or {}
        self.delay_s = delay_s
        self.bodies: list[dict[str, Any]] = []

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["path"] != "/v1/chat/completions":
            await self.app(scope, receive, send)
            return
        chunks = []
        while True:
            message = await receive()
            chunks.append(message.get("body", b""))
            if not message.get("more_body"):
                break
        raw = b"".join(chunks)
        self.bodies.append(json.loads(raw))
        if self.delay_s:
            await asyncio.sleep(self.delay_s)
        if len(self.bodies) <= self.fail_first:
            payload = json.dumps(
                {"error": {"message": f"injected fault {len(self.bodies)}", "type": "server_error"}}
            )
            headers = [(b"content-type", b"application/json")]
            headers += [(k.encode(), v.encode()) for k, v in self.headers.items()]
            await send({"type": "http.response.start", "status": self.status, "headers": headers})
            await send({"type": "http.response.body", "body": payload.encode()})
            return
        replayed = False

        async def replay() -> dict:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": raw, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)
