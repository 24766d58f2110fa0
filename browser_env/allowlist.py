"""Which URLs the environment may load: a host allowlist, checked on every request.

An entry is a host (``127.0.0.1``: any port) or ``host:port`` (only that port). Pages that are not
network requests (``about:blank``, ``data:``, ``blob:``) are always allowed; any other scheme
(``file:``, ``chrome:``, ``ftp:``) is refused, so an exploring agent cannot read the local disk.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from urllib.parse import urlsplit

LOCAL_SCHEMES = frozenset({"about", "data", "blob"})
NETWORK_SCHEMES = frozenset({"http", "https", "ws", "wss"})


@dataclass(frozen=True)
class Allowlist:
    """Hosts (optionally with a port) the browser may reach."""

    entries: frozenset[str]

    @classmethod
    def of(cls, hosts: Iterable[str]) -> Allowlist:
        cleaned = {h.strip().lower() for h in hosts if h and h.strip()}
        return cls(frozenset(cleaned))

    def reason_refused(self, url: str) -> str | None:
        """Why ``url`` may not be loaded, or ``None`` when it may."""
        try:
            parts = urlsplit(url)
            port = parts.port
        except ValueError as exc:
            return f"malformed url ({exc})"
        scheme = parts.scheme.lower()
        if scheme in LOCAL_SCHEMES:
            return None
        if scheme not in NETWORK_SCHEMES:
            return f"scheme {scheme or '(none)'!r} is not allowed"
        host = (parts.hostname or "").lower()
        if not host:
            return "no host in url"
        if host in self.entries:
            return None
        if port is None:
            port = 443 if scheme in ("https", "wss") else 80
        if f"{host}:{port}" in self.entries:
            return None
        return f"host {host}:{port} is not in the allowlist"

    def allows(self, url: str) -> bool:
        return self.reason_refused(url) is None


def hosts_of(urls: Iterable[str]) -> tuple[str, ...]:
    """The ``host:port`` of each URL: an allowlist that admits exactly these sites."""
    out = []
    for url in urls:
        parts = urlsplit(url)
        if parts.hostname:
            port = parts.port or (443 if parts.scheme in ("https", "wss") else 80)
            out.append(f"{parts.hostname}:{port}")
    return tuple(dict.fromkeys(out))
