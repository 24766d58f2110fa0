"""The bearer token checked before a request's body is read.

FastAPI reads and parses a route's body before it runs the route's dependencies, so the router's
``require_token`` alone let anyone without a token make the API read (and buffer) up to
``search.max_request_bytes`` per request. This ASGI middleware answers 401 from the headers
alone, for every ``/v1`` path, when ``search.auth_token`` is set; ``require_token`` stays on the
routers (it documents the scheme in OpenAPI and covers an app built without this middleware).
"""

from __future__ import annotations

import secrets

from starlette.types import ASGIApp, Receive, Scope, Send

from services.http import error_response

_CHALLENGE = {"WWW-Authenticate": "Bearer"}


class TokenBeforeBody:
    def __init__(self, app: ASGIApp, token: str | None, prefix: str = "/v1") -> None:
        self.app = app
        self.token = token
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.token is None or scope["type"] != "http" or not scope["path"].startswith(self.prefix):
            await self.app(scope, receive, send)
            return
        header = dict(scope["headers"]).get(b"authorization", b"").decode("latin-1")
        scheme, _, given = header.partition(" ")
        if scheme.lower() != "bearer" or not given:
            detail = "missing bearer token: send 'Authorization: Bearer <token>'"
        elif not secrets.compare_digest(given.strip().encode(), self.token.encode()):
            detail = "invalid bearer token"
        else:
            await self.app(scope, receive, send)
            return
        await error_response(401, detail, "unauthorized", _CHALLENGE)(scope, receive, send)
