"""normalise_url: one form per page, and distinct pages stay distinct."""

from __future__ import annotations

import pytest

from common.cache import InvalidURLError, normalise_url

SAME_PAGE = [
    # scheme and host case
    ("HTTP://LocalHost:7770/Catalog", "http://localhost:7770/Catalog"),
    # default ports dropped, others kept
    ("http://shop.com:80/a", "http://shop.com/a"),
    ("https://shop.com:443/a", "https://shop.com/a"),
    ("http://localhost:7780/admin", "http://localhost:7780/admin"),
    # fragment dropped
    ("http://shop.com/a#reviews", "http://shop.com/a"),
    # query sorted by name then value; blank values kept
    ("http://shop.com/s?q=shoes&page=2&color=", "http://shop.com/s?color=&page=2&q=shoes"),
    ("http://shop.com/s?b=2&a=1&a=0", "http://shop.com/s?a=0&a=1&b=2"),
    # one encoding of a space
    ("http://shop.com/s?q=nike+shoes", "http://shop.com/s?q=nike%20shoes"),
    # trailing slash dropped except the root; no path is the root
    ("http://shop.com/a/b/", "http://shop.com/a/b"),
    ("http://shop.com", "http://shop.com/"),
    ("  http://shop.com/  ", "http://shop.com/"),
    # IPv6 host keeps its brackets
    ("http://[::1]:80/x", "http://[::1]/x"),
]


@pytest.mark.parametrize(("url", "expected"), SAME_PAGE)
def test_normalises_to_the_canonical_form(url: str, expected: str) -> None:
    assert normalise_url(url) == expected


@pytest.mark.parametrize(("url", "expected"), SAME_PAGE)
def test_normalising_twice_changes_nothing(url: str, expected: str) -> None:
    assert normalise_url(normalise_url(url)) == normalise_url(url)


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ("http://shop.com/Catalog", "http://shop.com/catalog"),  # path case is the server's business
        ("http://shop.com/s?q=a", "http://shop.com/s?q=b"),
        ("http://shop.com:8080/", "http://shop.com/"),
        ("http://shop.com/", "https://shop.com/"),
        ("http://shop.com/a", "http://shop.com/a/b"),
        ("http://user@shop.com/", "http://shop.com/"),
    ],
)
def test_different_pages_stay_different(a: str, b: str) -> None:
    assert normalise_url(a) != normalise_url(b)


def test_urls_without_host_keep_their_path() -> None:
    assert normalise_url("about:blank") == "about:blank"
    assert normalise_url("/admin/sales/?b=1&a=2") == "/admin/sales?a=2&b=1"


@pytest.mark.parametrize(
    ("url", "reason"), [("", "empty URL"), ("   ", "empty URL"), ("http://shop.com:port/", "bad port")]
)
def test_unusable_urls_are_rejected_with_a_reason(url: str, reason: str) -> None:
    with pytest.raises(InvalidURLError, match=reason):
        normalise_url(url)
