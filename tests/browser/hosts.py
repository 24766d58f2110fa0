"""Small sites on loopback ports for the allowlist tests: each one logs every request it receives.

``Site(routes)`` serves ``{path: (status, headers, body)}``; a path not in ``routes`` is a 404. Body
and header text may hold ``{port}`` and the ``fill`` keys (``Site(ws=1234)``: ``{ws}``), filled in
when served. An ``EchoSocket`` answers every WebSocket message with ``echo:<message>`` and logs
each connection.
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from websockets.sync.server import ServerConnection, serve

Route = tuple[int, dict[str, str], str]


class Site:
    """One HTTP server on ``127.0.0.1:<free port>``; ``requests`` lists the paths it was asked for."""

    def __init__(self, routes: dict[str, Route] | None = None, **fill: object) -> None:
        self.routes: dict[str, Route] = dict(routes or {})
        self.fill = fill
        self.requests: list[str] = []
        site = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                site.requests.append(self.path)
                status, headers, body = site.routes.get(self.path, (404, {}, "<title>not found</title>"))
                data = site.filled(body).encode()
                self.send_response(status)
                for name, value in {"Content-Type": "text/html", **headers}.items():
                    self.send_header(name, site.filled(value))
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    def filled(self, text: str) -> str:
        for key, value in {"port": self.port, **self.fill}.items():
            text = text.replace("{" + key + "}", str(value))
        return text

    def url(self, path: str = "/") -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def __enter__(self) -> Site:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()


class EchoSocket:
    """A WebSocket server on a free loopback port; ``connections`` lists each handshake's path."""

    def __init__(self) -> None:
        self.connections: list[str] = []
        self._server = serve(self._handle, "127.0.0.1", 0)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    def _handle(self, ws: ServerConnection) -> None:
        self.connections.append(ws.request.path if ws.request else "?")
        for message in ws:
            ws.send(f"echo:{message}")

    @property
    def port(self) -> int:
        return int(self._server.socket.getsockname()[1])

    def __enter__(self) -> EchoSocket:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()


def page(title: str, body: str = "") -> Route:
    return 200, {}, f"<html><head><title>{title}</title></head><body>{body}</body></html>"


def redirect(location: str, status: int = 302) -> Route:
    return status, {"Location": location}, ""
