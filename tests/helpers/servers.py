"""Serve an ASGI app over real HTTP for a test (the project's ``LocalServer``)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from services.local_server import LocalServer


@contextmanager
def running_server(app: Any, *, startup_timeout_s: float = 20.0) -> Iterator[str]:
    """Serve ``app`` on a free loopback port and yield its base URL (``http://127.0.0.1:PORT``)."""
    with LocalServer(app, startup_timeout_s=startup_timeout_s) as server:
        yield server.url
