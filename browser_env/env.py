"""A headless Chromium tab set that speaks WebArena: observations in its text format, its actions.

``observe()`` fetches ``Accessibility.getFullAXTree`` over CDP and renders it with
:mod:`browser_env.axtree` (WebArena's processor, line by line), then parses the text with the
domain core so callers get an :class:`~common.observation.Observation` whose ``render()`` is the
text. ``step()`` runs one :class:`~common.actions.Action` the way WebArena's ``execute_action`` does,
with one deliberate difference: WebArena clicks the centre of the box measured when the page was
observed, so an element below the fold is clicked off screen and the click misses; we scroll the
element into view first (``DOM.scrollIntoViewIfNeeded``) and click the centre of its box measured
then (``DOM.getContentQuads``), as the issue asks. Any failure of an action comes back as a
:class:`StepResult` with ``ok=False`` and a message, never as an exception.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from playwright.sync_api import Browser, BrowserContext, CDPSession, Page, Request, Response, Route
from playwright.sync_api import Error as PlaywrightError

from browser_env.allowlist import Allowlist
from browser_env.axtree import NodeInfo, filter_viewport, render_observation
from browser_env.guard import REFUSED_HEADER, OnRefused, RefusingProxy
from common.actions import Action, ActionParseError, ActionType, parse_action
from common.observation import Observation, parse_observation

# Run in every document. A renderer-initiated navigation fires beforeunload in the old document
# before its request leaves, and a new tab comes from window.open or a link with a target, so reading
# these flags right after an action (same renderer, a task later) tells whether to wait, race-free.
_PAGE_SIGNALS_SCRIPT = """(() => {
  window.__websynthLeaving = false;
  window.__websynthPopups = 0;
  addEventListener('beforeunload', () => { window.__websynthLeaving = true; });
  const open = window.open;
  window.open = function (...args) {
    const opened = open.apply(this, args);
    if (opened) window.__websynthPopups += 1;
    return opened;
  };
  addEventListener('click', (event) => {
    const link = event.target instanceof Element ? event.target.closest('a[href][target]') : null;
    const target = link ? link.target.toLowerCase() : '';
    if (link && !['', '_self', '_parent', '_top'].includes(target)) {
      setTimeout(() => { if (!event.defaultPrevented) window.__websynthPopups += 1; }, 0);
    }
  }, true);
})();"""
# Read and clear: a navigation that was refused (answered 204) leaves the document in place, and
# its beforeunload flag must not make the next action wait for a navigation again.
# A navigation answered with one of these statuses commits no document (the page stays).
_NO_DOCUMENT_STATUSES = frozenset({204, 205})
_READ_PAGE_SIGNALS = """() => new Promise(resolve => setTimeout(() => {
  const signals = [window.__websynthLeaving === true, window.__websynthPopups || 0];
  window.__websynthLeaving = false;
  window.__websynthPopups = 0;
  resolve(signals);
}, 0))"""
_NO_REQUEST_GRACE_S = 2.0
_SCROLL_JS = {
    "up": "(document.scrollingElement || document.body).scrollTop = "
    "(document.scrollingElement || document.body).scrollTop - window.innerHeight;",
    "down": "(document.scrollingElement || document.body).scrollTop = "
    "(document.scrollingElement || document.body).scrollTop + window.innerHeight;",
}
# Names for keys that WebArena passes through unchanged and Playwright does not know.
_KEY_ALIASES = {
    "ctrl": "Control",
    "control": "Control",
    "cmd": "Meta",
    "alt": "Alt",
    "shift": "Shift",
    "space": "Space",
    "esc": "Escape",
    "arrowleft": "ArrowLeft",
}


@dataclass(frozen=True)
class EnvConfig:
    """How the environment's browser context is set up; the defaults are WebArena's."""

    allowed_hosts: tuple[str, ...] = ("127.0.0.1", "localhost")
    viewport_width: int = 1280
    viewport_height: int = 720
    action_timeout_ms: int = 10_000
    navigation_timeout_ms: int = 30_000
    screenshots: bool = False  # attach a PNG to every observation
    # WebArena's option (off by default there too): show only nodes at least 60% on screen
    current_viewport_only: bool = False


@dataclass(frozen=True)
class Snapshot:
    """One observation: WebArena's text, its parsed form, the URL, an optional PNG screenshot."""

    text: str
    observation: Observation = field(repr=False)
    url: str
    screenshot: bytes | None = field(default=None, repr=False)
    nodes: dict[str, NodeInfo] = field(default_factory=dict, repr=False)  # printed id -> DOM node


@dataclass(frozen=True)
class RefusedRequest:
    """A request the allowlist stopped, by the request routing or, below it, by the refusing proxy."""

    url: str
    reason: str
    navigation: bool  # a main-frame navigation rather than a sub-resource, a WebSocket, ...
    redirected_from: str | None = None  # the hop before, when a redirect led here


@dataclass(frozen=True)
class StepResult:
    """What one action did. ``ok=False`` carries the reason in ``error``; the page is still observed."""

    action: Action | None
    ok: bool
    error: str | None
    snapshot: Snapshot
    done: bool = False  # the action was ``stop``
    answer: str | None = None  # the ``stop`` answer
    refused: tuple[RefusedRequest, ...] = ()
    duration_s: float = 0.0


class ActionError(Exception):
    """An action that cannot run on this page; its message goes into ``StepResult.error``."""


class BrowserEnv:
    """One browser context (a fresh one per :meth:`reset`) with WebArena's observation and actions.

    Uses Playwright's sync API; call it from one thread.
    """

    def __init__(self, browser: Browser, config: EnvConfig | None = None) -> None:
        self.browser = browser
        self.config = config or EnvConfig()
        self.allowlist = Allowlist.of(self.config.allowed_hosts)
        self.refused: list[RefusedRequest] = []  # every refusal since the last reset
        self._refused_lock = threading.Lock()  # the refusing proxy records from its own threads
        self._proxy: RefusingProxy | None = None
        self._context: BrowserContext | None = None
        self._page: Page | None = None
        self._cdp: dict[Page, CDPSession] = {}
        self._last: Snapshot | None = None

    # ------------------------------------------------------------------ lifecycle
    def reset(self, url: str | None = None, *, storage_state: str | Path | dict | None = None) -> Snapshot:
        """Close everything, open a fresh context and one tab at ``url``.

        The context has no cookies or storage, unless ``storage_state`` gives a stored login
        (Playwright's ``storage_state`` JSON, a file or its parsed dict, as WebArena's
        ``.auth/<site>_state.json``).
        """
        self.close()
        self.refused = []
        self._proxy = RefusingProxy(self.allowlist, self._recorder(self.refused)).start()
        context = self.browser.new_context(
            viewport={"width": self.config.viewport_width, "height": self.config.viewport_height},
            device_scale_factor=1,
            service_workers="block",  # so the route below sees every request
            accept_downloads=False,
            storage_state=str(storage_state) if isinstance(storage_state, Path) else storage_state,
            proxy=self._proxy.playwright_proxy(),  # what the route cannot see: redirects, workers
        )
        context.set_default_timeout(self.config.action_timeout_ms)
        context.set_default_navigation_timeout(self.config.navigation_timeout_ms)
        context.add_init_script(_PAGE_SIGNALS_SCRIPT)
        context.route("**/*", self._guard)
        context.on("response", self._on_response)
        self._context = context
        self._page = context.new_page()
        if url is not None:
            reason = self.allowlist.reason_refused(url)
            if reason is not None:
                self._record(RefusedRequest(url, reason, navigation=True))
                raise ValueError(f"start url {url} refused: {reason}")
            already = len(self.refused)
            try:
                self._page.goto(url)
            except PlaywrightError:
                if _first_navigation(self.refused[already:]) is None:
                    raise  # a real failure (the site is down), not a refused redirect hop
            if (refused := _first_navigation(self.refused[already:])) is not None:
                raise ValueError(f"start url {url}: navigation to {_describe(refused)}")
        return self.observe()

    def close(self) -> None:
        if self._context is not None:
            with contextlib.suppress(PlaywrightError):
                self._context.close()
        if self._proxy is not None:
            self._proxy.stop()
        self._context, self._page, self._last, self._proxy = None, None, None, None
        self._cdp = {}

    @property
    def page(self) -> Page:
        if self._page is None:
            raise RuntimeError("the environment has no page: call reset() first")
        return self._page

    @property
    def context(self) -> BrowserContext:
        if self._context is None:
            raise RuntimeError("the environment has no context: call reset() first")
        return self._context

    @property
    def last_snapshot(self) -> Snapshot | None:
        return self._last

    # ------------------------------------------------------------------ observation
    def observe(self, screenshot: bool | None = None) -> Snapshot:
        """The current tab as WebArena renders it, with the tab header of all open tabs."""
        if self.page.is_closed():  # the page closed itself (window.close): WebArena's close_tab rule
            self._cdp.pop(self.page, None)
            pages = self.context.pages
            self._page = pages[-1] if pages else self.context.new_page()
        page = self.page
        nodes = self._session(page).send("Accessibility.getFullAXTree", {})["nodes"]
        pages = self.context.pages
        try:
            titles: list[str] | None = [p.title() for p in pages]
        except PlaywrightError:
            titles = None
        current = pages.index(page) if page in pages else 0
        viewport = self._viewport_filter(page) if self.config.current_viewport_only else None
        text, infos = render_observation(nodes, titles, current, n_tabs=len(pages), viewport=viewport)
        want_png = self.config.screenshots if screenshot is None else screenshot
        png = page.screenshot(type="png") if want_png else None
        snap = Snapshot(
            text=text, observation=parse_observation(text), url=page.url, screenshot=png, nodes=infos
        )
        self._last = snap
        return snap

    def _viewport_filter(self, page: Page) -> Callable[[list[dict]], list[dict]]:
        """WebArena's viewport filter over this page's boxes, measured the way WebArena does.

        Each node's box is its DOM node's ``getBoundingClientRect()`` (a text node's Range rect),
        read with ``DOM.resolveNode`` + ``Runtime.callFunctionOn`` as ``processors.py`` does; the
        window is ``screen.width`` x ``screen.height``. Two CDP calls per node: a big page costs
        a second or more, which is why the option is off unless asked for.
        """
        cdp = self._session(page)
        window = (float(page.evaluate("window.screen.width")), float(page.evaluate("window.screen.height")))

        def keep_on_screen(nodes: list[dict]) -> list[dict]:
            bounds: dict[str, list[float] | None] = {}
            for node in nodes:
                if "backendDOMNodeId" not in node:
                    bounds[node["nodeId"]] = None
                elif node.get("role", {}).get("value") == "RootWebArea":
                    bounds[node["nodeId"]] = [0.0, 0.0, 10.0, 10.0]
                else:
                    bounds[node["nodeId"]] = _client_rect(cdp, node["backendDOMNodeId"])
            return filter_viewport(nodes, bounds, window)

        return keep_on_screen

    # ------------------------------------------------------------------ actions
    def step(self, action: Action | str) -> StepResult:
        """Run one action and observe the result; a failure is reported in the result, not raised."""
        started = time.perf_counter()
        n_refused = len(self.refused)
        parsed: Action | None = None
        error: str | None = None
        try:
            parsed = action if isinstance(action, Action) else parse_action(action)
            if parsed.type is not ActionType.STOP:
                self._execute(parsed)
        except ActionParseError as exc:
            error = f"cannot parse action: {exc}"
        except ActionError as exc:
            error = str(exc)
        except PlaywrightError as exc:
            error = f"{parsed.type.value if parsed else 'action'} failed: {_first_line(exc)}"
        new_refusals = tuple(self.refused[n_refused:])
        if (refused := _first_navigation(new_refusals)) is not None:
            # A refused redirect hop ends goto with net::ERR_ABORTED: the refusal is the reason.
            error = f"navigation to {_describe(refused)}"
        snapshot = self._observe_after_action()
        return StepResult(
            action=parsed,
            ok=error is None,
            error=error,
            snapshot=snapshot,
            done=parsed is not None and parsed.is_stop,
            answer=parsed.text if parsed is not None and parsed.is_stop else None,
            refused=new_refusals,
            duration_s=time.perf_counter() - started,
        )

    def _observe_after_action(self) -> Snapshot:
        try:
            return self.observe()
        except PlaywrightError:
            # A document replaced while we read it: wait for the new one and read again.
            self.page.wait_for_load_state("load")
            return self.observe()

    def _execute(self, action: Action) -> None:
        kind = action.type
        page = self.page
        if kind in (ActionType.CLICK, ActionType.HOVER, ActionType.TYPE):
            x, y = self._element_centre(action.element_id or "")
            if kind is ActionType.HOVER:
                self._with_navigation(lambda: page.mouse.move(x, y))
                return

            def click_and_type() -> None:
                page.mouse.click(x, y)
                if kind is ActionType.TYPE:
                    page.keyboard.type(action.text or "")
                    if action.press_enter:
                        page.keyboard.press("Enter")

            self._with_navigation(click_and_type)
        elif kind is ActionType.PRESS:
            keys = _playwright_keys(action.text or "")
            self._with_navigation(lambda: page.keyboard.press(keys))
        elif kind is ActionType.SCROLL:
            page.evaluate(_SCROLL_JS[action.direction or "down"])
        elif kind is ActionType.GOTO:
            url = action.text or ""
            reason = self.allowlist.reason_refused(url)
            if reason is not None:
                self._record(RefusedRequest(url, reason, navigation=True))
                raise ActionError(f"navigation to {url} refused: {reason}")
            page.goto(url)
        elif kind is ActionType.GO_BACK:
            page.go_back()
        elif kind is ActionType.GO_FORWARD:
            page.go_forward()
        elif kind is ActionType.NEW_TAB:
            self._page = self.context.new_page()
        elif kind is ActionType.TAB_FOCUS:
            pages = self.context.pages
            index = action.tab_index if action.tab_index is not None else -1
            if not 0 <= index < len(pages):
                raise ActionError(f"tab_focus [{index}]: there is no tab {index} ({len(pages)} open)")
            self._page = pages[index]
            self._page.bring_to_front()
        elif kind is ActionType.CLOSE_TAB:
            self._cdp.pop(page, None)
            page.close()
            pages = self.context.pages
            self._page = pages[-1] if pages else self.context.new_page()
            self._page.bring_to_front()

    def _element_centre(self, element_id: str) -> tuple[float, float]:
        """Scroll the element into view and return the centre of its first on-screen box."""
        snap = self._last or self.observe()
        if element_id not in snap.observation:
            raise ActionError(
                f"element [{element_id}] is not in the current observation; choose an id from the page"
            )
        info = snap.nodes.get(element_id)
        if info is None:
            raise ActionError(f"element [{element_id}] has no DOM node to act on")
        cdp = self._session(self.page)
        try:
            cdp.send("DOM.scrollIntoViewIfNeeded", {"backendNodeId": info.backend_id})
            quads = cdp.send("DOM.getContentQuads", {"backendNodeId": info.backend_id})["quads"]
        except PlaywrightError as exc:
            detail = _first_line(exc)
            if "No node with given id" in detail or "Could not find node" in detail:
                raise ActionError(f"element [{element_id}] ({info.text}) is no longer on the page") from None
            raise ActionError(f"element [{element_id}] ({info.text}) cannot be acted on: {detail}") from None
        for quad in quads:
            xs, ys = quad[0::2], quad[1::2]
            if max(xs) - min(xs) > 0 and max(ys) - min(ys) > 0:
                return sum(xs) / 4, sum(ys) / 4
        raise ActionError(f"element [{element_id}] ({info.text}) is not visible (it has no on-screen box)")

    def _with_navigation(self, act: Callable[[], None]) -> None:
        """Run an input action, then wait for what it started: a navigation, new tabs.

        Playwright's mouse and keyboard calls return as soon as the input is dispatched, before a
        link's navigation commits or a new tab appears; observing then would read the old page, a
        half-built one, or a tab list without the new tab.
        """
        page = self.page
        requested: list[Request] = []  # the main frame's navigation requests, each redirect hop too
        ended: list[Request] = []  # those that failed or were answered without a document
        committed: list[bool] = []
        popups: list[Page] = []

        def on_request(req: Request) -> None:
            if req.is_navigation_request() and req.frame == page.main_frame:
                requested.append(req)

        def on_failed(req: Request) -> None:
            if req in requested:
                ended.append(req)

        def on_response(response: Response) -> None:
            if response.status in _NO_DOCUMENT_STATUSES and response.request in requested:
                ended.append(response.request)  # a refusal (ours) or the site's own 204

        def on_navigated(frame: object) -> None:
            if frame == page.main_frame:
                committed.append(True)

        listeners: list[tuple[str, Callable[..., None]]] = [
            ("request", on_request),
            ("requestfailed", on_failed),
            ("response", on_response),
            ("framenavigated", on_navigated),
            ("popup", popups.append),
        ]
        for event, listener in listeners:
            page.on(event, listener)
        try:
            act()
            try:
                leaving, opened = page.evaluate(_READ_PAGE_SIGNALS)
            except PlaywrightError:
                leaving, opened = True, 0  # the document went away under us: a navigation committed
            if leaving or requested or committed:
                self._wait_for_commit(page, requested, ended, committed)
            self._wait_for_popups(page, popups, int(opened))
        except PlaywrightError:
            if not page.is_closed():
                raise
            # The action closed its own tab (window.close); observe() moves to another one.
        finally:
            for event, listener in listeners:
                page.remove_listener(event, listener)

    def _wait_for_commit(
        self, page: Page, requested: list[Request], ended: list[Request], committed: list[bool]
    ) -> None:
        waited_from = time.monotonic()
        deadline = waited_from + self.config.navigation_timeout_ms / 1000
        while not committed and time.monotonic() < deadline:
            if requested and requested[-1] in ended:
                return  # the navigation failed, was refused, or had no document: the page stays
            if not requested and time.monotonic() - waited_from > _NO_REQUEST_GRACE_S:
                return  # beforeunload fired but no request followed: the page cancelled it
            page.wait_for_timeout(10)
        page.wait_for_load_state("load")

    def _wait_for_popups(self, page: Page, popups: list[Page], expected: int) -> None:
        """New tabs stay in the background (as in WebArena) but are listed once they have loaded."""
        deadline = time.monotonic() + _NO_REQUEST_GRACE_S
        while len(popups) < expected and time.monotonic() < deadline:
            page.wait_for_timeout(10)
        for popup in popups:
            with contextlib.suppress(PlaywrightError):
                popup.wait_for_load_state("load")

    # ------------------------------------------------------------------ plumbing
    def _session(self, page: Page) -> CDPSession:
        session = self._cdp.get(page)
        if session is None:
            session = self.context.new_cdp_session(page)
            self._cdp[page] = session
        return session

    def _guard(self, route: Route, request: Request) -> None:
        """Let allowed requests through; refuse and record the rest.

        This sees the first request of each fetch and navigation (Playwright follows redirects
        itself, unrouted); :mod:`browser_env.guard`'s proxy refuses whatever this cannot see.
        A refused sub-resource is aborted. A refused main-frame navigation is answered with an
        empty ``204 No Content``, which browsers treat as "stay on the current page": aborting it
        instead would replace the page with Chromium's error page.
        """
        reason = self.allowlist.reason_refused(request.url)
        if reason is None:
            route.continue_()
            return
        is_nav = _is_main_navigation(request)
        self._record(RefusedRequest(request.url, reason, navigation=is_nav))
        if is_nav:
            route.fulfill(status=204, body="")
        else:
            route.abort("blockedbyclient")

    def _record(self, refusal: RefusedRequest, into: list[RefusedRequest] | None = None) -> int:
        """Append a refusal (to this context's list unless told) and return its index there."""
        records = self.refused if into is None else into
        with self._refused_lock:
            records.append(refusal)
            return len(records) - 1

    def _recorder(self, records: list[RefusedRequest]) -> OnRefused:
        """What the proxy calls from its threads; bound to this context's list, so a late call from a
        closed context's proxy cannot land in the next context's count."""
        return lambda url, reason: self._record(RefusedRequest(url, reason, navigation=False), records)

    def _on_response(self, response: Response) -> None:
        """The proxy's 204 names its record: mark it a navigation when it answered the main frame's."""
        marker = response.headers.get(REFUSED_HEADER)
        if marker is None or not marker.isdigit():
            return
        index, records = int(marker), self.refused
        # A site could send the header itself: trust it only for the URL the proxy recorded.
        if index >= len(records) or records[index].url != response.url:
            return
        request = response.request
        hop = request.redirected_from
        records[index] = replace(
            records[index],
            navigation=_is_main_navigation(request),
            redirected_from=hop.url if hop is not None else None,
        )


def _is_main_navigation(request: Request) -> bool:
    try:
        return request.is_navigation_request() and request.frame.parent_frame is None
    except PlaywrightError:  # a worker's request has no frame
        return False


def _first_navigation(refusals: list[RefusedRequest] | tuple[RefusedRequest, ...]) -> RefusedRequest | None:
    return next((r for r in refusals if r.navigation), None)


def _describe(refused: RefusedRequest) -> str:
    via = f" (redirected from {refused.redirected_from})" if refused.redirected_from else ""
    return f"{refused.url}{via} refused: {refused.reason}"


_CLIENT_RECT_JS = """function() {
  if (this.nodeType == 3) {
    var range = document.createRange();
    range.selectNode(this);
    var rect = range.getBoundingClientRect().toJSON();
    range.detach();
    return rect;
  }
  return this.getBoundingClientRect().toJSON();
}"""


def _client_rect(cdp: CDPSession, backend_id: int) -> list[float] | None:
    """``[x, y, width, height]`` of a DOM node in viewport coordinates; None when it has none."""
    try:
        handle = cdp.send("DOM.resolveNode", {"backendNodeId": int(backend_id)})
        rect = cdp.send(
            "Runtime.callFunctionOn",
            {
                "objectId": handle["object"]["objectId"],
                "functionDeclaration": _CLIENT_RECT_JS,
                "returnByValue": True,
            },
        )["result"]["value"]
    except (PlaywrightError, KeyError):
        return None
    return [rect["x"], rect["y"], rect["width"], rect["height"]]


def _playwright_keys(key_comb: str) -> str:
    """WebArena's mapped key combo in Playwright's names; ``Meta`` is ``Control`` off macOS."""
    keys = [_KEY_ALIASES.get(k.lower(), k) for k in key_comb.split("+")]
    return "+".join("Control" if k == "Meta" else k for k in keys)


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
