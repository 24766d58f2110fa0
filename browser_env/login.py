"""Stored browser logins for ``capture``: Playwright ``storage_state`` files, made as WebArena makes them.

WebArena's ``browser_env/auto_login.py`` logs in by filling each site's form in a fresh context
and saves ``context.storage_state()`` to ``./.auth/<sites>_state.json``; its task configs name
that file, and every episode starts in a context made from it. Here a state file comes from:

- a login script: ``fn(page)`` that fills a login form (a ``module:function`` or
  ``path/to/file.py:function``), run in a fresh context after opening ``--url``;
- WebArena's own logins (``webarena_login``): the forms and public accounts of its shopping,
  shopping_admin, reddit and gitlab sites, following ``auto_login.py`` (these need the live
  sites, which this project's machines cannot reach: they are not exercised by its tests);
- a cookie file exported from a browser: Netscape ``cookies.txt``, a JSON list of cookies (the
  common browser-extension export), or a Playwright state file.

``check_login`` opens a page with a state and tells whether it still looks logged in (the URL is
not redirected, and an expected text is on the page), as ``auto_login.is_expired`` does.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from playwright.sync_api import Browser, Page
from playwright.sync_api import Error as PlaywrightError

LoginScript = Callable[[Page], None]

# WebArena's accounts (browser_env/env_config.py of web-arena-x/webarena): public test accounts
WEBARENA_ACCOUNTS = {
    "reddit": ("MarvelsGrantMan136", "test1234"),
    "gitlab": ("byteblaze", "hello1234"),
    "shopping": ("emma.lopez@gmail.com", "Password.123"),
    "shopping_admin": ("admin", "admin1234"),
}


class LoginError(Exception):
    """A login that could not be made or read; the message names the file or step."""


def _shopping(page: Page, base: str) -> None:
    user, password = WEBARENA_ACCOUNTS["shopping"]
    page.goto(f"{base}/customer/account/login/")
    page.get_by_label("Email", exact=True).fill(user)
    page.get_by_label("Password", exact=True).fill(password)
    page.get_by_role("button", name="Sign In").click()


def _shopping_admin(page: Page, base: str) -> None:
    user, password = WEBARENA_ACCOUNTS["shopping_admin"]
    page.goto(base)
    page.get_by_placeholder("user name").fill(user)
    page.get_by_placeholder("password").fill(password)
    page.get_by_role("button", name="Sign in").click()


def _reddit(page: Page, base: str) -> None:
    user, password = WEBARENA_ACCOUNTS["reddit"]
    page.goto(f"{base}/login")
    page.get_by_label("Username").fill(user)
    page.get_by_label("Password").fill(password)
    page.get_by_role("button", name="Log in").click()


def _gitlab(page: Page, base: str) -> None:
    user, password = WEBARENA_ACCOUNTS["gitlab"]
    page.goto(f"{base}/users/sign_in")
    page.get_by_test_id("username-field").fill(user)
    page.get_by_test_id("password-field").fill(password)
    page.get_by_test_id("sign-in-button").click()


WEBARENA_SITES: dict[str, Callable[[Page, str], None]] = {
    "shopping": _shopping,
    "shopping_admin": _shopping_admin,
    "reddit": _reddit,
    "gitlab": _gitlab,
}


def webarena_login(combo: str, sites: Mapping[str, str]) -> LoginScript:
    """A script logging into each site of ``combo`` (``gitlab`` or ``gitlab.reddit``, as the file names).

    ``sites`` maps WebArena's variables (``SHOPPING``...) to base URLs.
    """
    names = combo.split(".")
    unknown = [n for n in names if n not in WEBARENA_SITES]
    if unknown:
        raise LoginError(f"no WebArena login for {unknown}; known: {', '.join(WEBARENA_SITES)}")
    missing = [n.upper() for n in names if not sites.get(n.upper())]
    if missing:
        raise LoginError(f"set {', '.join(f'{m}=http://HOST:PORT' for m in missing)} (or pass --site)")

    def login(page: Page) -> None:
        for name in names:
            WEBARENA_SITES[name](page, sites[name.upper()].rstrip("/"))

    return login


def load_login_script(spec: str) -> LoginScript:
    """``module:function`` or ``path/to/file.py:function`` -> the function."""
    where, sep, name = spec.rpartition(":")
    if not sep or not where or not name:
        raise LoginError(f"--script {spec!r}: write it as module:function or path/to/file.py:function")
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise LoginError(f"--script: {path} does not exist")
            module_spec = importlib.util.spec_from_file_location(f"websynth_login_{path.stem}", path)
            assert module_spec is not None and module_spec.loader is not None
            module = importlib.util.module_from_spec(module_spec)
            module_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
        function = getattr(module, name)
    except (ImportError, AttributeError, SyntaxError) as exc:
        raise LoginError(f"--script {spec!r}: {type(exc).__name__}: {exc}") from exc
    if not callable(function):
        raise LoginError(f"--script {spec!r} is not a function")
    return function


_SAME_SITE = {"lax": "Lax", "strict": "Strict", "none": "None", "no_restriction": "None"}


def _browser_cookie(raw: Mapping[str, Any], where: str) -> dict[str, Any]:
    """A browser-export cookie (Chrome's and Firefox's extensions write these keys) as Playwright's."""
    try:
        cookie: dict[str, Any] = {
            "name": str(raw["name"]),
            "value": str(raw["value"]),
            "domain": str(raw["domain"]),
            "path": str(raw.get("path") or "/"),
        }
    except KeyError as exc:
        raise LoginError(f"{where}: a cookie without {exc.args[0]!r}") from exc
    expires = raw.get("expires", raw.get("expirationDate"))
    cookie["expires"] = float(expires) if expires not in (None, "", -1) and not raw.get("session") else -1
    cookie["httpOnly"] = bool(raw.get("httpOnly", False))
    cookie["secure"] = bool(raw.get("secure", False))
    same_site = _SAME_SITE.get(str(raw.get("sameSite", "")).lower())
    if same_site:
        cookie["sameSite"] = same_site
    return cookie


def _netscape_cookies(text: str, where: str) -> list[dict[str, Any]]:
    cookies = []
    for number, line in enumerate(text.splitlines(), start=1):
        http_only = line.startswith("#HttpOnly_")
        if http_only:
            line = line.removeprefix("#HttpOnly_")
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 7:
            raise LoginError(f"{where} line {number}: a cookies.txt line has 7 tab-separated fields")
        domain, _subdomains, path, secure, expires, name, value = fields
        cookies.append(
            {
                "name": name,
                "value": value,
                "domain": domain,
                "path": path or "/",
                "expires": float(expires) if expires.strip() not in ("", "0") else -1,
                "httpOnly": http_only,
                "secure": secure.upper() == "TRUE",
            }
        )
    return cookies


def state_from_cookie_file(path: Path) -> dict[str, Any]:
    """A Playwright storage state from a cookie file (cookies.txt, JSON list, or a state file)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise LoginError(f"cannot read the cookie file {path}: {exc}") from exc
    stripped = text.lstrip()
    if stripped.startswith(("[", "{")):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LoginError(f"{path} is not valid JSON: {exc}") from exc
        if isinstance(data, dict) and isinstance(data.get("cookies"), list):
            return {"cookies": data["cookies"], "origins": data.get("origins", [])}
        if isinstance(data, list) and all(isinstance(c, dict) for c in data):
            return {"cookies": [_browser_cookie(c, str(path)) for c in data], "origins": []}
        raise LoginError(f"{path}: expected a list of cookies or a Playwright state ({{'cookies': [...]}})")
    cookies = _netscape_cookies(text, str(path))
    if not cookies:
        raise LoginError(f"{path} holds no cookies")
    return {"cookies": cookies, "origins": []}


def save_login(
    browser: Browser,
    out: Path,
    *,
    script: LoginScript | None = None,
    state: dict[str, Any] | None = None,
    start_url: str | None = None,
) -> Path:
    """Run ``script`` (after opening ``start_url``) in a context that starts from ``state``; save it.

    The file is written whole or not at all (a temporary file renamed into place).
    """
    try:
        context = browser.new_context(storage_state=state)
    except PlaywrightError as exc:
        raise LoginError(f"the browser refused these cookies: {str(exc).splitlines()[0]}") from exc
    try:
        page = context.new_page()
        if start_url:
            page.goto(start_url)
        if script is not None:
            try:
                script(page)
            except PlaywrightError:
                raise
            except Exception as exc:  # the user's script: its failure is a message, not a traceback
                raise LoginError(f"the login script failed: {type(exc).__name__}: {exc}") from exc
            page.wait_for_load_state("load")
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = out.with_name(out.name + ".part")
        context.storage_state(path=str(partial))
        os.replace(partial, out)
    except PlaywrightError as exc:
        raise LoginError(f"the login failed: {str(exc).splitlines()[0]}") from exc
    finally:
        context.close()
    return out


def check_login(browser: Browser, state_file: Path, url: str, expect: str | None = None) -> str | None:
    """Why ``url`` does not look logged in with ``state_file`` (redirected, text missing), or None.

    The text is looked for in what the page shows, not in its source (a script may hold it).
    """
    context = browser.new_context(storage_state=str(state_file))
    try:
        page = context.new_page()
        page.goto(url)
        page.wait_for_load_state("load")
        if page.url.rstrip("/") != url.rstrip("/"):
            return f"{url} redirected to {page.url} (a login page?)"
        if expect and expect not in page.locator("body").inner_text():
            return f"{url} does not show {expect!r}"
        return None
    except PlaywrightError as exc:
        return f"cannot open {url}: {str(exc).splitlines()[0]}"
    finally:
        context.close()
