"""Which URLs the environment may load: a host allowlist, checked on every request and connection.

An entry is a host (``127.0.0.1``: any port) or ``host:port`` (only that port); an IPv6 address is
written in brackets (``[::1]``, ``[::1]:8080``). Pages that are not network requests
(``about:blank``, ``data:``, ``blob:``) are always allowed; any other scheme (``file:``, ``chrome:``,
``ftp:``) is refused, so an exploring agent cannot read the local disk.

Entries are plain host names or addresses: no wildcards, ranges or lists. The same entries become
Chromium's proxy bypass rules (:mod:`browser_env.guard`), where ``*`` or ``/16`` would admit more
than this class does, so :meth:`Allowlist.of` refuses them.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from urllib.parse import urlsplit

LOCAL_SCHEMES = frozenset({"about", "data", "blob"})
NETWORK_SCHEMES = frozenset({"http", "https", "ws", "wss"})
_NAME = r"[a-z0-9](?:[a-z0-9._-]*[a-z0-9])?"
_IPV6 = r"\[[0-9a-f:.]+\]"
_ENTRY_RE = re.compile(rf"^(?P<host>{_NAME}|{_IPV6})(?::(?P<port>[0-9]{{1,5}}))?$")


@dataclass(frozen=True)
class Allowlist:
    """Hosts (optionally with a port) the browser may reach; entries as :meth:`of` normalised them."""

    entries: frozenset[str]

    @classmethod
    def of(cls, hosts: Iterable[str]) -> Allowlist:
        """Normalise (lower case, no blanks) and validate; a malformed entry raises ``ValueError``."""
        cleaned = set()
        for raw in hosts:
            entry = (raw or "").strip().lower()
            if not entry:
                continue
            match = _ENTRY_RE.match(entry)
            port = match.group("port") if match else None
            if match is None or (port is not None and not 0 < int(port) < 65536):
                raise ValueError(
                    f"allowlist entry {raw!r} is not a host or host:port "
                    "(no scheme, path, wildcard or range; IPv6 in brackets)"
                )
            cleaned.add(entry)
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
        if port is None:
            port = 443 if scheme in ("https", "wss") else 80
        return self.reason_refused_host(host, port)

    def reason_refused_host(self, host: str, port: int) -> str | None:
        """Why a connection to ``host:port`` may not be made, or ``None`` when it may."""
        name = _bracketed(host.lower())
        if name in self.entries or f"{name}:{port}" in self.entries:
            return None
        return f"host {name}:{port} is not in the allowlist"

    def allows(self, url: str) -> bool:
        return self.reason_refused(url) is None


def hosts_of(urls: Iterable[str]) -> tuple[str, ...]:
    """The ``host:port`` of each URL: an allowlist that admits exactly these sites."""
    out = []
    for url in urls:
        parts = urlsplit(url)
        if parts.hostname:
            port = parts.port or (443 if parts.scheme in ("https", "wss") else 80)
            out.append(f"{_bracketed(parts.hostname)}:{port}")
    return tuple(dict.fromkeys(out))


def _bracketed(host: str) -> str:
    """An IPv6 address as URLs and entries write it: ``[::1]``."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host
