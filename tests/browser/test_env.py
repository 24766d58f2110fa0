"""The environment's actions in real Chromium: on the example site and on pages made for them."""

from __future__ import annotations

import pytest

from browser_env import Snapshot, StaticServer
from common.observation import Element
from tests.browser.conftest import CheckedEnv

pytestmark = pytest.mark.browser

BREEZE = "Breeze Sport Wireless Earbuds, IPX7 Waterproof, Charging Case (Coral)"


def element(snapshot: Snapshot, role: str, text: str) -> Element:
    found = [e for e in snapshot.observation.elements if e.role == role and e.text == text]
    assert found, f"no {role} {text!r} on {snapshot.url}"
    return found[0]


def test_click_on_a_link_navigates_and_returns_the_new_page(
    env: CheckedEnv, site_server: StaticServer
) -> None:
    home = env.reset(site_server.url("index.html"))
    assert home.observation.title == "Harbor Lane Market"
    link = element(home, "link", BREEZE)
    result = env.step(f"click [{link.id}]")
    assert result.ok and result.error is None
    assert result.snapshot.url == site_server.url("breeze-sport-wireless-earbuds.html")
    assert result.snapshot.observation.title == BREEZE
    assert element(result.snapshot, "heading", BREEZE).depth >= 1
    assert result.snapshot.text != home.text


def test_type_fills_the_field_and_press_enter_submits_it(env: CheckedEnv, site_server: StaticServer) -> None:
    home = env.reset(site_server.url("index.html"))
    box = element(home, "combobox", "Search")
    assert "disabled: True" in element(home, "button", "Search").line
    typed = env.step(f"type [{box.id}] [Aurora ANC headphones] [0]")
    assert typed.ok and typed.snapshot.url == home.url  # no Enter: still on the home page
    assert env.page.evaluate("document.querySelector('input[name=q]').value") == "Aurora ANC headphones"
    after = typed.snapshot.observation.get(box.id)
    assert after is not None and after.prop("focused") == "True"
    assert [c.text for c in after.children] == ["Aurora ANC headphones"]
    assert element(typed.snapshot, "button", "Search").prop("disabled") is None  # the page's script ran
    submitted = env.step("press [Enter]")
    assert submitted.ok
    assert submitted.snapshot.url == site_server.url("search.html?q=Aurora+ANC+headphones")
    assert submitted.snapshot.observation.title == "Search results for: 'Aurora ANC headphones'"


def test_type_with_the_enter_flag_submits_in_one_step(env: CheckedEnv, site_server: StaticServer) -> None:
    home = env.reset(site_server.url("index.html"))
    box = element(home, "combobox", "Search")
    result = env.step(f"type [{box.id}] [ear cushions]")  # WebArena's default flag is [1]
    assert result.ok and result.snapshot.url == site_server.url("search.html?q=ear+cushions")


def test_go_back_and_go_forward_return(env: CheckedEnv, site_server: StaticServer) -> None:
    home = env.reset(site_server.url("index.html"))
    env.step(f"click [{element(home, 'menuitem', 'Electronics').id}]")
    assert env.page.url == site_server.url("electronics.html")
    back = env.step("go_back")
    assert back.ok and back.snapshot.url == home.url
    assert back.snapshot.observation.title == "Harbor Lane Market"
    forward = env.step("go_forward")
    assert forward.ok and forward.snapshot.url == site_server.url("electronics.html")
    assert forward.snapshot.observation.title == "Electronics"


def test_action_on_a_missing_element_is_a_clear_error(env: CheckedEnv, site_server: StaticServer) -> None:
    home = env.reset(site_server.url("index.html"))
    missing = str(max(int(e.id) for e in home.observation.elements) + 1000)
    for action in (f"click [{missing}]", f"type [{missing}] [x] [0]", f"hover [{missing}]"):
        result = env.step(action)
        assert not result.ok
        assert result.error == (
            f"element [{missing}] is not in the current observation; choose an id from the page"
        )
        assert result.snapshot.url == home.url and result.snapshot.text == home.text


def test_unparsable_action_is_a_clear_error(env: CheckedEnv, site_server: StaticServer) -> None:
    home = env.reset(site_server.url("index.html"))
    result = env.step("click [abc]")
    assert not result.ok and result.action is None
    assert result.error is not None and result.error.startswith("cannot parse action: ")
    assert "element id must be digits" in result.error
    assert result.snapshot.text == home.text


def test_elements_without_a_box_are_clear_errors(env: CheckedEnv, pages_server: StaticServer) -> None:
    page = env.reset(pages_server.url("actions.html"))
    tiny = env.step(f"click [{element(page, 'link', 'Tiny link').id}]")
    assert not tiny.ok and tiny.error is not None and "is not visible" in tiny.error
    option = env.step(f"click [{element(page, 'option', 'Large').id}]")  # inside a closed <select>
    assert not option.ok and option.error is not None and "cannot be acted on" in option.error
    assert env.page.url == page.url


def test_click_scrolls_an_element_below_the_fold_into_view(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    page = env.reset(pages_server.url("actions.html"))
    assert env.page.evaluate("window.scrollY") == 0
    result = env.step(f"click [{element(page, 'button', 'Far button').id}]")
    assert result.ok and env.page.evaluate("window.scrollY") > 0
    assert element(result.snapshot, "StaticText", "Far clicked")


def test_hover_moves_the_mouse_over_the_element(env: CheckedEnv, pages_server: StaticServer) -> None:
    page = env.reset(pages_server.url("actions.html"))
    result = env.step(f"hover [{element(page, 'button', 'Hover me').id}]")
    assert result.ok and element(result.snapshot, "StaticText", "Hovered")


def test_press_key_combos_with_meta_as_control(env: CheckedEnv, pages_server: StaticServer) -> None:
    page = env.reset(pages_server.url("actions.html"))
    env.step(f"type [{element(page, 'textbox', 'Notes').id}] [abc def] [0]")
    value = "document.getElementById('notes').value"
    assert env.step("press [backspace]").ok and env.page.evaluate(value) == "abc de"
    assert env.step("press [Meta+a]").ok  # WebArena turns Meta into Control off macOS: select all
    assert env.step("press [Backspace]").ok and env.page.evaluate(value) == ""
    bad = env.step("press [NoSuchKey]")
    assert not bad.ok and bad.error is not None and 'Unknown key: "NoSuchKey"' in bad.error


def test_scroll_moves_by_one_viewport(env: CheckedEnv, pages_server: StaticServer) -> None:
    env.reset(pages_server.url("actions.html"))
    assert env.step("scroll [down]").ok
    assert env.page.evaluate("window.scrollY") == env.page.evaluate("window.innerHeight") == 720
    assert env.step("scroll [up]").ok and env.page.evaluate("window.scrollY") == 0


def test_navigation_outside_the_allowlist_is_refused_and_recorded(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    page = env.reset(pages_server.url("actions.html"))
    goto = env.step("goto [http://example.com/]")
    assert not goto.ok and goto.error is not None
    assert goto.error.startswith("navigation to http://example.com/ refused: host example.com:80")
    assert goto.snapshot.url == page.url
    link = env.step(f"click [{element(page, 'link', 'Outside link').id}]")
    assert not link.ok and link.error is not None and "blocked.invalid" in link.error
    assert link.snapshot.url == page.url and link.snapshot.observation.title == "Actions"  # page kept
    assert [(r.url, r.navigation) for r in link.refused] == [("http://blocked.invalid/page", True)]
    # The refused link fired beforeunload in a page that stays: its navigation signal is cleared.
    assert env.page.evaluate("window.__websynthLeaving") is False
    local = env.step("goto [file:///etc/passwd]")
    assert not local.ok and local.error is not None and "scheme 'file' is not allowed" in local.error
    assert [r.url for r in env.refused] == [
        "http://example.com/",
        "http://blocked.invalid/page",
        "file:///etc/passwd",
    ]


def test_sub_resources_from_other_hosts_are_refused(env: CheckedEnv, pages_server: StaticServer) -> None:
    page = env.reset(pages_server.url("outside.html"))
    assert [(r.url, r.navigation) for r in env.refused] == [("http://203.0.113.7/logo.png", False)]
    assert element(page, "img", "Logo")


def test_tabs_open_focus_and_close(
    env: CheckedEnv, pages_server: StaticServer, site_server: StaticServer
) -> None:
    env.reset(site_server.url("index.html"))
    opened = env.step("new_tab")
    assert opened.snapshot.text.startswith("Tab 0: Harbor Lane Market | Tab 1 (current): \n\n")
    env.step(f"goto [{pages_server.url('actions.html')}]")
    missing = env.step("tab_focus [5]")
    assert not missing.ok and missing.error == "tab_focus [5]: there is no tab 5 (2 open)"
    first = env.step("tab_focus [0]")
    assert first.ok and first.snapshot.text.startswith(
        "Tab 0 (current): Harbor Lane Market | Tab 1: Actions\n\n"
    )
    closed = env.step("close_tab")
    assert closed.ok and closed.snapshot.text.startswith("Tab 0 (current): Actions\n\n")
    assert closed.snapshot.url == pages_server.url("actions.html")


def test_stop_ends_with_the_answer_and_screenshots_on_request(
    env: CheckedEnv, site_server: StaticServer
) -> None:
    home = env.reset(site_server.url("index.html"))
    assert home.screenshot is None
    stop = env.step("stop [$89.99]")
    assert stop.ok and stop.done and stop.answer == "$89.99" and stop.snapshot.url == home.url
    shot = env.observe(screenshot=True)
    assert shot.screenshot is not None and shot.screenshot.startswith(b"\x89PNG\r\n\x1a\n")


def test_new_tabs_from_the_page_are_listed_once_loaded_and_a_tab_may_close_itself(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    page = env.reset(pages_server.url("popups.html"))
    scripted = env.step(f"click [{element(page, 'button', 'Open with script').id}]")
    assert scripted.ok and scripted.snapshot.text.startswith("Tab 0 (current): Popups | Tab 1: Popups\n\n")
    linked = env.step(f"click [{element(scripted.snapshot, 'link', 'Open in a new tab').id}]")
    assert linked.snapshot.text.startswith(
        "Tab 0 (current): Popups | Tab 1: Popups | Tab 2: Repeated text\n\n"
    )
    assert linked.snapshot.url == page.url  # the new tabs stay in the background, as in WebArena
    opened = env.step("tab_focus [1]").snapshot  # opened by script, so its script may close it
    assert opened.url == pages_server.url("popups.html?opened")
    closed = env.step(f"click [{element(opened, 'button', 'Close this tab').id}]")
    assert closed.ok  # the current tab is gone: the last tab becomes current (WebArena's close_tab)
    assert closed.snapshot.text.startswith("Tab 0: Popups | Tab 1 (current): Repeated text\n\n")
