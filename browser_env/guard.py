"""The allowlist below Playwright: every connection to a host it does not admit ends in a local sink.

Playwright's request routing sees the first request of a navigation and nothing after it: Chromium
follows the hops of a redirect unrouted (Playwright continues them itself), so an allowed page that
redirects to another port loads it. ``route_web_socket`` is no help for WebSockets either: it
replaces the page's ``WebSocket`` class in script, and a worker's WebSocket passes it.

So each browser context gets a proxy (``new_context(proxy=RefusingProxy.playwright_proxy())``)
whose bypass rules are the allowlist entries: an admitted host is reached directly, as without a
proxy (same connections, same ``net::`` errors); every other connection, whoever opens it (a
redirect hop, a worker, a popup, a prefetch), goes to this SOCKS5 server, which never connects
anywhere. It records the request it is sent and answers it itself:

- an HTTP request (a WebSocket handshake too) gets ``204 No Content`` with the header
  ``X-WebSynth-Refused: <record index>``: Chromium keeps the current page for a navigation answered
  204 (as for the refusals of the request routing), and the environment reads the header to learn
  which record was a main-frame navigation;
- anything else (a TLS handshake) is closed after it is recorded;
- a connection that sends nothing (a speculative preconnect) is closed unrecorded: nothing was
  requested.

If this server is gone, Chromium cannot reach the proxy and the request fails: the rule fails closed.
"""

from __future__ import annotations

import contextlib
import re
import socket
import socketserver
import struct
import threading
from collections.abc import Callable
from typing import Any

from playwright.sync_api import ProxySettings

from browser_env.allowlist import Allowlist

REFUSED_HEADER = "x-websynth-refused"
# (url, reason) of a refused request -> the index of its record, echoed in REFUSED_HEADER
OnRefused = Callable[[str, str], int]

_IDLE_TIMEOUT_S = 30.0  # a preconnected socket that never sends a request
_MAX_HEAD_BYTES = 64 * 1024
_METHOD_SO_FAR = re.compile(rb"[A-Z]{1,12}(?: |$)")
_REQUEST_LINE = re.compile(rb"[A-Z]{1,12} \S+ HTTP/1\.[01]\r\n")


class RefusingProxy:
    """A SOCKS5 server on loopback that answers, and records, every connection sent to it."""

    def __init__(
        self, allowlist: Allowlist, on_refused: OnRefused, idle_timeout_s: float = _IDLE_TIMEOUT_S
    ) -> None:
        self.allowlist = allowlist
        self.on_refused = on_refused
        self.idle_timeout_s = idle_timeout_s
        self._server = _Server(("127.0.0.1", 0), _Handler)
        self._server.proxy = self
        self._thread: threading.Thread | None = None
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    def playwright_proxy(self) -> ProxySettings:
        """Proxy settings for ``browser.new_context``: admitted hosts bypass it, nothing else does.

        ``<-loopback>`` removes Chromium's implicit bypass of localhost and 127.0.0.1, so a
        loopback port outside the allowlist is sent here too.
        """
        bypass = ["<-loopback>", *sorted(self.allowlist.entries)]
        return {"server": f"socks5://127.0.0.1:{self.port}", "bypass": ",".join(bypass)}

    def start(self) -> RefusingProxy:
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._server.serve_forever,
                kwargs={"poll_interval": 0.05},  # stop() waits for one poll
                name="refusing-proxy",
                daemon=True,
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self._server.server_close()
        with self._lock:
            sockets, self._open = list(self._open), set()
        for sock in sockets:  # idle preconnects would otherwise hold their thread until the timeout
            with contextlib.suppress(OSError):
                sock.close()

    def __enter__(self) -> RefusingProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ one connection
    def _serve(self, conn: socket.socket) -> None:
        with self._lock:
            self._open.add(conn)
        try:
            conn.settimeout(self.idle_timeout_s)
            target = _socks_connect(conn)
            if target is None:
                return
            host, port = target
            reason = self.allowlist.reason_refused_host(host, port) or (
                # Chromium bypasses the proxy for admitted hosts; one sent here anyway (a bypass
                # rule Chromium reads otherwise than the allowlist does) is refused all the same.
                f"host {host}:{port} reached the proxy (not bypassed)"
            )
            conn.sendall(b"\x05\x00\x00\x01" + bytes(6))  # "connected": the request comes to us
            head = _read_head(conn)
            if not head:
                return
            if not _REQUEST_LINE.match(head):
                scheme = "https" if head[:1] == b"\x16" else "tcp"  # 0x16: a TLS handshake record
                self.on_refused(f"{scheme}://{_authority(host, port)}/", reason)
                return
            url = _request_url(head, host, port)
            index = self.on_refused(url, reason)
            conn.sendall(
                b"HTTP/1.1 204 No Content\r\n"
                + f"{REFUSED_HEADER}: {index}\r\n".encode()
                + b"Content-Length: 0\r\nConnection: close\r\n\r\n"
            )
        except OSError:
            return  # the browser went away (context closed) or the socket timed out
        finally:
            with self._lock:
                self._open.discard(conn)


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    proxy: RefusingProxy


class _Handler(socketserver.BaseRequestHandler):
    server: _Server

    def handle(self) -> None:
        self.server.proxy._serve(self.request)


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError("closed during the SOCKS handshake")
        data += chunk
    return data


def _socks_connect(conn: socket.socket) -> tuple[str, int] | None:
    """The SOCKS5 greeting and CONNECT request (RFC 1928, no authentication); the target or None."""
    version, n_methods = _recv_exact(conn, 2)
    methods = _recv_exact(conn, n_methods)
    if version != 5 or 0 not in methods:
        conn.sendall(b"\x05\xff")
        return None
    conn.sendall(b"\x05\x00")
    version, command, _, address_type = _recv_exact(conn, 4)
    if address_type == 1:
        host = socket.inet_ntop(socket.AF_INET, _recv_exact(conn, 4))
    elif address_type == 3:
        host = _recv_exact(conn, _recv_exact(conn, 1)[0]).decode("idna").lower()
    elif address_type == 4:
        host = socket.inet_ntop(socket.AF_INET6, _recv_exact(conn, 16))
    else:
        conn.sendall(b"\x05\x08\x00\x01" + bytes(6))  # address type not supported
        return None
    (port,) = struct.unpack(">H", _recv_exact(conn, 2))
    if version != 5 or command != 1:
        conn.sendall(b"\x05\x07\x00\x01" + bytes(6))  # only CONNECT
        return None
    return host, port


def _read_head(conn: socket.socket) -> bytes:
    """The request head (up to the blank line), or the first bytes of something that is not HTTP."""
    data = b""
    while b"\r\n\r\n" not in data and len(data) < _MAX_HEAD_BYTES:
        try:
            chunk = conn.recv(4096)
        except TimeoutError:
            break  # nothing more came: a preconnect that was never used, if nothing came at all
        if not chunk:
            break
        data += chunk
        if not _METHOD_SO_FAR.match(data[:16]):
            break  # not an HTTP request line: no need to wait for more
    return data


def _request_url(head: bytes, host: str, port: int) -> str:
    """The URL an HTTP request head asked for (``ws://`` for a WebSocket handshake)."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    target = parts[1] if len(parts) > 1 else "/"
    headers: dict[str, Any] = {}
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if sep:
            headers[name.strip().lower()] = value.strip()
    if "://" in target:
        return target
    websocket = headers.get("upgrade", "").lower() == "websocket"
    scheme = "ws" if websocket else "http"
    authority = headers.get("host") or _authority(host, port)
    return f"{scheme}://{authority}{target}"


def _authority(host: str, port: int) -> str:
    name = f"[{host}]" if ":" in host else host
    return f"{name}:{port}"
