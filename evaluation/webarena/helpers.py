"""The ``func:`` helpers of ``program_html``, without ``eval``.

Upstream evaluates strings such as ``func:shopping_get_sku_latest_review_rating('B09BCM56J7')``
with Python's ``eval``. Here the call is parsed with ``ast`` (a helper name, literal arguments,
and ``__page__`` for the page), checked against the five helpers that WebArena's and the Lite
file's configs use, and dispatched to a function below; anything else is a clear error, never
code run. ``__last_url__`` is replaced by the page's URL first, as upstream does.

The shopping helpers read the Magento REST API of the *shopping* site with the admin account
(``settings.webarena.shopping_admin_user/password``), as upstream does; they return the same
strings upstream's do.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import httpx

if TYPE_CHECKING:
    from playwright.sync_api import Page


class HelperError(ValueError):
    """A ``func:`` expression that is not a known helper call, or a helper that failed."""


@dataclass(frozen=True)
class SiteAccess:
    """What the helpers need to reach the sites: the shopping base URL and its admin account."""

    shopping: str | None = None
    admin_user: str = "admin"
    admin_password: str = "admin1234"
    timeout_s: float = 30.0


def reddit_get_post_url(url: str) -> str:
    """``http://host/f/<forum>/<post id>/`` of a post or comment URL; other URLs unchanged."""
    parsed = urlparse(url)
    parts = parsed.path.split("/")
    if len(parts) < 4 or parts[1] != "f":
        return url
    return f"{parsed.scheme}://{parsed.netloc}/f/{parts[2]}/{parts[3]}/"


_GITLAB_ROLE_JS = """(account) => {
  const accounts = document.querySelectorAll("td[data-label='Account'] span.gl-avatar-labeled-sublabel");
  let index = -1;
  for (let i = 0; i < accounts.length; i++) {
    if (accounts[i].outerText === '@' + account) { index = i; break; }
  }
  return document.querySelectorAll("td.col-max-role span")[index].outerText;
}"""


def gitlab_get_project_memeber_role(page: Page, account_name: str) -> str:
    """The role shown for ``@account_name`` on a GitLab project-members page ("" if not found).

    (The misspelling is upstream's helper name, kept so configs name it as they do.)
    """
    try:
        return str(page.evaluate(_GITLAB_ROLE_JS, account_name))
    except Exception:  # upstream returns "" for any failure (no such row, not the members page)
        return ""


def _shopping(access: SiteAccess) -> str:
    if not access.shopping:
        raise HelperError("this check reads the shopping site's REST API: set WEBSYNTH_WEBARENA__SHOPPING")
    return access.shopping.rstrip("/")


def _admin_get(access: SiteAccess, path: str, params: dict[str, str] | None = None) -> Any:
    base = _shopping(access)
    with httpx.Client(timeout=access.timeout_s) as client:
        token = client.post(
            f"{base}/rest/default/V1/integration/admin/token",
            json={"username": access.admin_user, "password": access.admin_password},
        )
        if token.status_code != 200:
            raise HelperError(f"the shopping site refused the admin login ({token.status_code})")
        response = client.get(
            f"{base}{path}", params=params, headers={"Authorization": f"Bearer {token.json()}"}
        )
    if response.status_code != 200:
        raise HelperError(f"GET {path} on the shopping site answered {response.status_code}")
    return response.json()


def shopping_get_latest_order_url(access: SiteAccess) -> str:
    orders = _admin_get(
        access,
        "/rest/V1/orders",
        {
            "searchCriteria[sortOrders][0][field]": "created_at",
            "searchCriteria[sortOrders][0][direction]": "DESC",
            "searchCriteria[pageSize]": "1",
        },
    )
    order_id = int(orders["items"][0]["increment_id"])
    return f"{_shopping(access)}/sales/order/view/order_id/{order_id}/"


def _latest_review(access: SiteAccess, sku: str) -> dict[str, Any] | None:
    reviews = _admin_get(access, f"/rest/V1/products/{sku}/reviews")
    return reviews[-1] if reviews else None


def shopping_get_sku_latest_review_author(access: SiteAccess, sku: str) -> str:
    review = _latest_review(access, sku)
    return "" if review is None else str(review["nickname"])


def shopping_get_sku_latest_review_rating(access: SiteAccess, sku: str) -> str:
    review = _latest_review(access, sku)
    return "" if review is None else str(review["ratings"][0]["percent"])


_PAGE_HELPERS = {"gitlab_get_project_memeber_role": gitlab_get_project_memeber_role}
_SITE_HELPERS = {
    "shopping_get_latest_order_url": shopping_get_latest_order_url,
    "shopping_get_sku_latest_review_author": shopping_get_sku_latest_review_author,
    "shopping_get_sku_latest_review_rating": shopping_get_sku_latest_review_rating,
}
_PURE_HELPERS = {"reddit_get_post_url": reddit_get_post_url}
HELPERS = sorted({*_PAGE_HELPERS, *_SITE_HELPERS, *_PURE_HELPERS})


def parse_call(expression: str) -> tuple[str, list[Any]]:
    """``(name, args)`` of ``name(arg, ...)``; ``__page__`` / ``page`` stand for the page."""
    try:
        node = ast.parse(expression.strip(), mode="eval").body
    except SyntaxError:
        raise HelperError(f"func: {expression!r} is not a helper call") from None
    if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name) or node.keywords:
        raise HelperError(f"func: {expression!r} is not a helper call")
    args: list[Any] = []
    for arg in node.args:
        if isinstance(arg, ast.Name) and arg.id in ("__page__", "page"):
            args.append(_PAGE)
        elif isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            args.append(arg.value)
        else:
            raise HelperError(f"func: {expression!r}: arguments must be strings or __page__")
    if node.func.id not in HELPERS:
        raise HelperError(f"func: unknown helper {node.func.id!r} (known: {', '.join(HELPERS)})")
    return node.func.id, args


_PAGE = object()


def call_helper(expression: str, page: Page, access: SiteAccess) -> str:
    """Run a ``func:`` expression (without the prefix) for the page; HelperError when it fails."""
    name, args = parse_call(expression.replace("__last_url__", page.url))
    values = [page if a is _PAGE else a for a in args]
    try:
        if name in _PAGE_HELPERS:
            return _PAGE_HELPERS[name](*values)
        if name in _SITE_HELPERS:
            return _SITE_HELPERS[name](access, *values)
        return _PURE_HELPERS[name](*values)
    except TypeError as exc:
        raise HelperError(f"func: {expression!r}: {exc}") from None
    except (httpx.HTTPError, KeyError, IndexError, ValueError) as exc:
        if isinstance(exc, HelperError):
            raise
        raise HelperError(f"func: {expression!r} failed: {type(exc).__name__}: {exc}") from None
