"""Which URLs the environment may load (no browser)."""

from __future__ import annotations

import pytest

from browser_env.allowlist import Allowlist, hosts_of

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
