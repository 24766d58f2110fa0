"""An ASGI app under a real uvicorn server in a thread of this process, on a loopback port.

The demo runs its three model services this way, and the tests and benchmarks run every service
they need this way: the socket is bound before uvicorn starts (port 0 picks a free one, so parallel
runs never collide) and the URL is known at once.
"""

from __future__ import annotations

import socket
import threading
import time
from types import TracebackType
from typing import Any, Self

import uvicorn


class LocalServer:
    """``LocalServer(app, port).start()``; ``OSError`` when the port is taken, ``RuntimeError``
    when the server does not come up within ``startup_timeout_s``."""

    def __init__(
        self, app: Any, port: int = 0, *, name: str = "server", startup_timeout_s: float = 60
    ) -> None:
        self.name = name
        self.startup_timeout_s = startup_timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind(("127.0.0.1", port))
        except OSError:
            self.sock.close()
            raise
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        config = uvicorn.Config(app, log_level="warning", lifespan="on", timeout_graceful_shutdown=2)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True, name=name
        )

    def start(self) -> Self:
        self.thread.start()
        deadline = time.monotonic() + self.startup_timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the {self.name} did not start on {self.url}")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
        self.sock.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *_: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.stop()
