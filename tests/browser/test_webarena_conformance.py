"""``observe()`` against WebArena's own observation processor, on the same pages in one Chromium.

WebArena's ``TextObervationProcessor`` (from the ``libwebarena`` package: upstream's
``browser_env/processors.py``) runs on the very Playwright page and CDP session our environment
uses, with and without ``current_viewport_only``, and before and after scrolling. The texts must
be equal character for character, ids included (both read the same CDP tree).

Glue, and the only one: upstream targets Chromium 112, and this machine runs Debian's 156. The
CDP session handed to upstream passes ``Accessibility.getFullAXTree`` through
``adapt_chromium_nodes``, the declared 156 -> 112 mappings (no InlineTextBox, no ``url``, ``img``,
``HeaderAsNonLandmark`` / ``FooterAsNonLandmark``, ``Details``); everything after that fetch
(de-duplication, bounds, viewport filter, DFS, StaticText cleaning, tab header) is upstream's
code. A separate test pins what each mapping does on a real page.
"""

from __future__ import annotations

from typing import Any

import pytest
from playwright.sync_api import Browser, CDPSession

from browser_env import BrowserEnv, EnvConfig, StaticServer
from browser_env.axtree import adapt_chromium_nodes
from tests.browser.conftest import CheckedEnv
from tests.helpers.libwebarena import upstream

pytestmark = pytest.mark.browser

VIEWPORT = {"width": 1280, "height": 720}
PAGES = ["dropped.html", "names.html", "properties.html", "repeated.html", "sections.html", "long.html"]
SITE_PAGES = ["index.html", "electronics.html", "aurora-anc-wireless-over-ear-headphones-reviews.html"]


class Chromium112Session:
    """A CDP session whose accessibility tree reads as Chromium 112's (the declared mappings)."""

    def __init__(self, session: CDPSession) -> None:
        self.session = session

    def send(self, method: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
        result = self.session.send(method, params or {})
        if method == "Accessibility.getFullAXTree":
            return {**result, "nodes": adapt_chromium_nodes(result["nodes"])}
        return result


def upstream_text(env: BrowserEnv, viewport_only: bool) -> str:
    processors = upstream("browser_env.processors")
    processor = processors.TextObervationProcessor("accessibility_tree", viewport_only, VIEWPORT)
    return processor.process(env.page, Chromium112Session(env._session(env.page)))


def compare(env: CheckedEnv, viewport_only: bool) -> str:
    ours = env.observe().text
    theirs = upstream_text(env, viewport_only)
    assert ours == theirs
    return ours


@pytest.fixture
def viewport_env(browser: Browser) -> CheckedEnv:
    environment = CheckedEnv(browser, EnvConfig(allowed_hosts=("127.0.0.1",), current_viewport_only=True))
    yield environment
    environment.close()


@pytest.mark.parametrize("name", PAGES)
def test_whole_page_text_equals_webarenas(env: CheckedEnv, pages_server: StaticServer, name: str) -> None:
    env.reset(pages_server.url(name))
    text = compare(env, viewport_only=False)
    assert text.count("\n") > 3


@pytest.mark.parametrize("name", SITE_PAGES)
def test_example_site_text_equals_webarenas(env: CheckedEnv, site_server: StaticServer, name: str) -> None:
    env.reset(site_server.url(name))
    compare(env, viewport_only=False)


@pytest.mark.parametrize("name", ["long.html", "sections.html", "names.html"])
def test_viewport_only_text_equals_webarenas_before_and_after_scrolling(
    viewport_env: CheckedEnv, pages_server: StaticServer, name: str
) -> None:
    viewport_env.reset(pages_server.url(name))
    first = compare(viewport_env, viewport_only=True)
    viewport_env.step("scroll [down]")
    compare(viewport_env, viewport_only=True)
    if name == "long.html":
        # the filter really filters: rows below the fold are missing at first, then shown
        assert "button 'Row 1'" in first and "button 'Row 12'" not in first
        scrolled = viewport_env.observe().text
        assert "button 'Row 12'" in scrolled and "button 'Row 1'" not in scrolled


def test_viewport_only_drops_offscreen_partial_and_zero_size_nodes(
    viewport_env: CheckedEnv, env: CheckedEnv, pages_server: StaticServer
) -> None:
    whole = env.reset(pages_server.url("long.html")).text
    visible = viewport_env.reset(pages_server.url("long.html")).text
    for line in ("link 'Zero size link'", "button 'Row 14'", "heading 'Bottom heading'"):
        assert line in whole and line not in visible
    assert "link 'Top link'" in visible and "button 'Row 6'" in visible


def test_chromium_156_roles_read_as_112s(env: CheckedEnv, pages_server: StaticServer) -> None:
    text = env.reset(pages_server.url("sections.html")).text
    roles = [line.strip().split(" ", 2)[1] for line in text.split("\n")[2:]]
    assert "sectionheader" not in roles and "sectionfooter" not in roles
    assert roles.count("HeaderAsNonLandmark") == 2 and roles.count("FooterAsNonLandmark") == 2
    # both <details> are Details; the fieldset and the role="group" div stay group
    assert roles.count("Details") == 2
    assert "group 'Delivery'" in text and "group 'Toolbar group'" in text
    assert "DisclosureTriangle 'Shipping details' expanded: False" in text
