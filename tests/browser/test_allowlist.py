"""Which URLs the environment may load, and the refusing proxy over raw sockets (no browser)."""

from __future__ import annotations

import socket
import struct
from collections.abc import Iterator

import pytest

from browser_env.allowlist import Allowlist, hosts_of
from browser_env.guard import REFUSED_HEADER, RefusingProxy

ALLOW = Allowlist.of(["127.0.0.1", "Shop.Example:8080"])


@pytest.mark.parametrize(
    "url",
    [
        "http://127.0.0.1/",
        "http://127.0.0.1:5000/a?b=c",
        "https://127.0.0.1/x",
        "http://shop.example:8080/cart",
        "about:blank",
        "data:text/html,<p>x</p>",
        "blob:http://127.0.0.1/uuid",
    ],
)
def test_allowed(url: str) -> None:
    assert ALLOW.allows(url) and ALLOW.reason_refused(url) is None


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("http://example.com/", "host example.com:80 is not in the allowlist"),
        ("http://shop.example/cart", "host shop.example:80 is not in the allowlist"),  # wrong port
        ("https://shop.example:8443/", "host shop.example:8443 is not in the allowlist"),
        ("http://127.0.0.2/", "host 127.0.0.2:80 is not in the allowlist"),
        ("file:///etc/passwd", "scheme 'file' is not allowed"),
        ("chrome://settings", "scheme 'chrome' is not allowed"),
        ("http:///nohost", "no host in url"),
        ("http://127.0.0.1:99999/", "malformed url"),
        ("relative/path", "scheme '(none)' is not allowed"),
    ],
)
def test_refused_with_a_reason(url: str, reason: str) -> None:
    assert not ALLOW.allows(url)
    assert (ALLOW.reason_refused(url) or "").startswith(reason)


def test_hosts_of_start_urls() -> None:
    urls = ["http://127.0.0.1:4000/index.html", "http://127.0.0.1:4000/x", "https://a.test/"]
    assert hosts_of(urls) == ("127.0.0.1:4000", "a.test:443")


@pytest.mark.parametrize(
    "entry",
    [
        "*.example",
        ".example",
        "10.0.0.0/8",
        "http://127.0.0.1",
        "a.test,b.test",
        "a.test:99999",
        "<-loopback>",
        "::1",
    ],
)
def test_entries_that_would_admit_more_as_proxy_bypass_rules_are_refused(entry: str) -> None:
    # The entries become Chromium's proxy bypass rules, where these mean wildcards, ranges or lists.
    with pytest.raises(ValueError, match="is not a host or host:port"):
        Allowlist.of([entry])


def test_ipv6_entries_are_written_in_brackets() -> None:
    allow = Allowlist.of(["[::1]:8080", " Shop.Example "])
    assert allow.entries == frozenset({"[::1]:8080", "shop.example"})
    assert allow.allows("http://[::1]:8080/x") and not allow.allows("http://[::1]:8081/x")
    assert allow.reason_refused_host("::1", 9) == "host [::1]:9 is not in the allowlist"
    assert hosts_of(["http://[::1]:8080/a"]) == ("[::1]:8080",)


def test_the_proxy_bypass_list_starts_with_the_loopback_rule() -> None:
    # Chromium's later bypass rules win: a "<-loopback>" after "127.0.0.1:4000" cancels that entry,
    # and every request to the allowed port would be refused.
    proxy = RefusingProxy(Allowlist.of(["localhost:4000", "127.0.0.1:4000"]), lambda url, reason: 0)
    try:
        settings = proxy.playwright_proxy()
        assert settings == {
            "server": f"socks5://127.0.0.1:{proxy.port}",
            "bypass": "<-loopback>,127.0.0.1:4000,localhost:4000",
        }
    finally:
        proxy.stop()


class FakeRefusalRecorder:
    """Collects what the proxy refused, as the environment's list would."""

    def __init__(self) -> None:
        self.refused: list[tuple[str, str]] = []

    def __call__(self, url: str, reason: str) -> int:
        self.refused.append((url, reason))
        return len(self.refused) - 1


Proxy = tuple[RefusingProxy, FakeRefusalRecorder]


@pytest.fixture
def proxy() -> Iterator[Proxy]:
    recorder = FakeRefusalRecorder()
    with RefusingProxy(Allowlist.of(["127.0.0.1:4000"]), recorder, idle_timeout_s=0.3) as running:
        yield running, recorder


def socks_connect(port: int, host: str, target_port: int) -> socket.socket:
    """A SOCKS5 CONNECT by host name, as Chromium sends it; the reply must be "succeeded"."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.sendall(b"\x05\x01\x00")
    assert sock.recv(2) == b"\x05\x00"
    name = host.encode()
    sock.sendall(b"\x05\x01\x00\x03" + bytes([len(name)]) + name + struct.pack(">H", target_port))
    assert sock.recv(10) == b"\x05\x00\x00\x01" + bytes(6)
    return sock


def read_all(sock: socket.socket) -> bytes:
    data = b""
    while chunk := sock.recv(4096):
        data += chunk
    return data


def test_the_proxy_answers_a_refused_request_itself_and_names_its_record(
    proxy: Proxy,
) -> None:
    running, recorder = proxy
    with socks_connect(running.port, "blocked.test", 80) as sock:
        sock.sendall(b"GET /secret?a=1 HTTP/1.1\r\nHost: blocked.test\r\n\r\n")
        reply = read_all(sock)
    assert reply.startswith(b"HTTP/1.1 204 No Content\r\n")
    assert f"{REFUSED_HEADER}: 0\r\n".encode() in reply
    assert recorder.refused == [
        ("http://blocked.test/secret?a=1", "host blocked.test:80 is not in the allowlist")
    ]


def test_the_proxy_records_a_websocket_handshake_as_ws(proxy: Proxy) -> None:
    running, recorder = proxy
    with socks_connect(running.port, "127.0.0.1", 4001) as sock:
        sock.sendall(
            b"GET /feed HTTP/1.1\r\nHost: 127.0.0.1:4001\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\r\n"
        )
        assert read_all(sock).startswith(b"HTTP/1.1 204")
    assert recorder.refused == [("ws://127.0.0.1:4001/feed", "host 127.0.0.1:4001 is not in the allowlist")]


def test_the_proxy_records_and_closes_what_is_not_http(proxy: Proxy) -> None:
    running, recorder = proxy
    with socks_connect(running.port, "blocked.test", 443) as sock:
        sock.sendall(b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03")  # the start of a TLS ClientHello
        assert read_all(sock) == b""
    assert recorder.refused == [
        ("https://blocked.test:443/", "host blocked.test:443 is not in the allowlist")
    ]


def test_an_idle_connection_is_closed_unrecorded(proxy: Proxy) -> None:
    running, recorder = proxy
    with socks_connect(running.port, "blocked.test", 80) as sock:  # a preconnect: nothing is sent
        assert read_all(sock) == b""  # closed after the idle timeout
    assert recorder.refused == []


def test_an_admitted_host_sent_to_the_proxy_is_refused_all_the_same(
    proxy: Proxy,
) -> None:
    running, recorder = proxy
    with socks_connect(running.port, "127.0.0.1", 4000) as sock:
        sock.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1:4000\r\n\r\n")
        assert read_all(sock).startswith(b"HTTP/1.1 204")
    assert recorder.refused == [
        ("http://127.0.0.1:4000/", "host 127.0.0.1:4000 reached the proxy (not bypassed)")
    ]


def test_the_proxy_speaks_only_socks5_connect(proxy: Proxy) -> None:
    running, recorder = proxy
    with socket.create_connection(("127.0.0.1", running.port), timeout=5) as sock:
        sock.sendall(b"\x04\x01\x00")  # SOCKS4
        assert read_all(sock) == b"\x05\xff"
    with socket.create_connection(("127.0.0.1", running.port), timeout=5) as sock:
        sock.sendall(b"\x05\x01\x00")
        assert sock.recv(2) == b"\x05\x00"
        sock.sendall(b"\x05\x02\x00\x01\x7f\x00\x00\x01\x00\x50")  # BIND, not CONNECT
        assert read_all(sock)[:2] == b"\x05\x07"
    assert recorder.refused == []
