"""Start pages for search jobs, taken from the real site in the real browser.

A search job starts from a page in WebArena's text format and its URL; a WebArena task config
carries only the URL (with placeholders such as ``__SHOPPING__``) and the name of a stored login.
``capture_start_page`` opens the start URL (several tabs when it holds `` |AND| ``, page 0
current, as WebArena's ``envs.py`` does) in a fresh context of a :class:`BrowserEnv`, logged in
when given a stored browser state, and returns exactly what ``observe()`` gives there.

Stored logins are Playwright ``storage_state`` JSON files, one per site (or per site pair), as
WebArena's ``browser_env/auto_login.py`` writes them to ``./.auth/<site>_state.json`` and the
configs name them in ``storage_state``. ``browser_env.login`` makes them.

``capture_task_configs`` fills the ``state`` of each config of a task file: placeholders are
replaced by the sites' base URLs (WebArena's ``SHOPPING``, ``GITLAB``, ... variables), each
distinct start page is captured once and shared by the configs that start there, and every site
is probed once first, so a site that is down costs one short probe, not a browser timeout per task.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
from playwright.sync_api import Error as PlaywrightError

from browser_env.env import BrowserEnv

TAB_SEPARATOR = " |AND| "
# WebArena's placeholders in test.raw.json and the environment variables that hold each site's URL
PLACEHOLDERS = {
    "__SHOPPING_ADMIN__": "SHOPPING_ADMIN",  # before __SHOPPING__: replaced longest first
    "__SHOPPING__": "SHOPPING",
    "__REDDIT__": "REDDIT",
    "__GITLAB__": "GITLAB",
    "__WIKIPEDIA__": "WIKIPEDIA",
    "__MAP__": "MAP",
    "__HOMEPAGE__": "HOMEPAGE",
}


class CaptureError(Exception):
    """A start page that could not be taken; the message says why and what to do.

    ``unreachable`` marks a site that did not answer (as opposed to a config or login problem).
    """

    def __init__(self, message: str, *, unreachable: bool = False) -> None:
        super().__init__(message)
        self.unreachable = unreachable


@dataclass(frozen=True)
class StartPage:
    """A captured start page: WebArena's text of the current tab and the URL the browser shows."""

    text: str
    url: str
    requested_url: str  # the first tab's URL as given; differs from ``url`` after a redirect

    @property
    def redirected(self) -> bool:
        return self.url.rstrip("/") != self.requested_url.rstrip("/")


def capture_start_page(
    env: BrowserEnv, start_url: str, *, storage_state: str | Path | dict | None = None
) -> StartPage:
    """Open ``start_url`` (tabs split on `` |AND| ``) logged in with ``storage_state`` and observe it."""
    urls = [u.strip() for u in start_url.split(TAB_SEPARATOR) if u.strip()]
    if not urls:
        raise CaptureError("the start URL is empty")
    env.reset(storage_state=storage_state)
    refused = env.allowlist.reason_refused(urls[0])
    if refused is not None:
        raise CaptureError(f"start url {urls[0]} refused: {refused} (allow its host)")
    try:
        response = env.page.goto(urls[0])
    except PlaywrightError as exc:
        message = str(exc).splitlines()[0]
        raise CaptureError(f"cannot open {urls[0]}: {message}", unreachable="net::ERR_" in message) from exc
    if response is not None and response.status >= 400:  # an error page is no start page
        raise CaptureError(f"{urls[0]} answered HTTP {response.status} {response.status_text}".rstrip())
    snapshot = env.observe()
    for url in urls[1:]:
        for action in ("new_tab", f"goto [{url}]"):
            result = env.step(action)
            if not result.ok:
                raise CaptureError(f"cannot open the tab {url}: {result.error}")
    if len(urls) > 1:
        result = env.step("tab_focus [0]")
        if not result.ok:
            raise CaptureError(f"cannot return to the first tab: {result.error}")
        snapshot = result.snapshot
    return StartPage(text=snapshot.text, url=snapshot.url, requested_url=urls[0])


def probe(url: str, timeout_s: float = 5.0) -> str | None:
    """Why ``url``'s site does not answer HTTP (refused, timed out, unknown host), or None if it does.

    Any HTTP answer, an error status included, counts as reachable: the browser shows that page.
    """
    try:
        httpx.get(url, timeout=timeout_s, follow_redirects=False)
    except httpx.TimeoutException:
        return f"no answer within {timeout_s:.0f} s"
    except httpx.HTTPError as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


def resolve_placeholders(text: str, sites: Mapping[str, str]) -> str:
    """``text`` with every WebArena placeholder replaced by its site's base URL.

    ``sites`` maps variable names (``SHOPPING``) to URLs; a placeholder whose site is not given
    raises ``CaptureError`` naming the variable to set.
    """
    for placeholder, variable in PLACEHOLDERS.items():
        if placeholder in text:
            base = sites.get(variable)
            if not base:
                raise CaptureError(
                    f"{placeholder} needs the {variable.lower()} site's URL: set {variable}=http://HOST:PORT "
                    f"(WebArena's variable) or pass --site {variable.lower()}=URL"
                )
            text = text.replace(placeholder, base.rstrip("/"))
    return text


def login_state_path(config: Mapping[str, Any], auth_dir: Path) -> Path | None:
    """The stored login a config names: ``./.auth/x_state.json`` is ``auth_dir/x_state.json``."""
    named = config.get("storage_state")
    if not named:
        return None
    return auth_dir / Path(str(named)).name


@dataclass
class ConfigOutcome:
    """What happened to one config: captured, kept (it had a page), or why it has no page."""

    index: int
    task_id: str | None
    start_url: str
    status: str  # "captured", "kept" or "failed"
    reason: str | None = None
    unreachable_site: str | None = None  # the origin that did not answer, when that is the reason
    redirected_to: str | None = None


def capture_task_configs(
    configs: list[dict[str, Any]],
    env: BrowserEnv,
    *,
    sites: Mapping[str, str],
    auth_dir: Path,
    refresh: bool = False,
    on_page: Callable[[int, int], None] | None = None,
) -> tuple[list[dict[str, Any]], list[ConfigOutcome]]:
    """Every config with its start page in ``state`` where it could be taken, and one outcome per config.

    Placeholders are replaced throughout a config (as WebArena's ``generate_test_data.py`` does),
    ``start_url`` becomes the URL the browser shows; a config that failed is written as it came
    (without ``state``). A config that already has a ``state`` is
    kept as it is unless ``refresh``, so rerunning on the output file fills only what is missing.
    A config whose site is down, whose login file is missing, or whose page failed keeps no
    ``state`` (the search API refuses it, naming the reason) and its outcome says why.
    ``on_page(done, total)`` reports progress over the distinct pages.
    """
    filled: list[dict[str, Any]] = []
    outcomes: list[ConfigOutcome] = []
    wanted: dict[tuple[str, Path | None], list[int]] = {}
    for index, config in enumerate(configs):
        task_id = str(config["task_id"]) if config.get("task_id") is not None else None
        raw_url = str(config.get("start_url") or "")
        if config.get("state") and not refresh:
            filled.append(dict(config))
            outcomes.append(ConfigOutcome(index, task_id, raw_url, "kept"))
            continue
        try:
            resolved = json.loads(resolve_placeholders(json.dumps(config), sites))
            if not resolved.get("start_url"):
                raise CaptureError("the config has no start_url")
            state_file = login_state_path(resolved, auth_dir)
            if state_file is not None and not state_file.is_file():
                raise CaptureError(
                    f"its stored login {config['storage_state']} is not in {auth_dir}: create "
                    f"{state_file} with `websynth save-login` (or point --auth-dir at WebArena's .auth)"
                )
        except CaptureError as exc:
            filled.append({k: v for k, v in config.items() if k != "state"})
            outcomes.append(ConfigOutcome(index, task_id, raw_url, "failed", str(exc)))
            continue
        resolved.pop("state", None)
        filled.append(resolved)
        outcomes.append(ConfigOutcome(index, task_id, resolved["start_url"], "failed", "not captured"))
        wanted.setdefault((resolved["start_url"], state_file), []).append(index)

    down: dict[str, str | None] = {}  # origin -> why it does not answer
    for done, ((start_url, state_file), indices) in enumerate(wanted.items()):
        first = start_url.split(TAB_SEPARATOR)[0].strip()
        parts = urlsplit(first)
        origin = f"{parts.scheme}://{parts.netloc}"
        if origin not in down:
            down[origin] = probe(first)
        try:
            if down[origin] is not None:
                raise CaptureError(f"the site {origin} is unreachable ({down[origin]})", unreachable=True)
            page = capture_start_page(env, start_url, storage_state=state_file)
        except CaptureError as exc:
            for i in indices:  # as it came, placeholders included, so a rerun can use other site URLs
                filled[i] = {k: v for k, v in configs[i].items() if k != "state"}
                outcomes[i].reason = str(exc)
                outcomes[i].unreachable_site = origin if exc.unreachable else None
        else:
            for i in indices:
                filled[i]["state"] = page.text
                filled[i]["start_url"] = page.url
                outcomes[i].status, outcomes[i].reason = "captured", None
                outcomes[i].redirected_to = page.url if page.redirected else None
        if on_page is not None:
            on_page(done + 1, len(wanted))
    env.close()
    return filled, outcomes
