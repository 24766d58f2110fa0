"""WebArena's format rules, checked on real Chromium pages written to exercise them.

Ids are Chromium's and differ between page loads, so the expected trees below are compared with
every ``[id]`` written as ``[#]``; everything else (roles, names, properties, tabs, depths) must
match exactly.
"""

from __future__ import annotations

import re

import pytest

from browser_env import StaticServer
from tests.browser.conftest import CheckedEnv

pytestmark = pytest.mark.browser

IGNORED = ("focusable", "editable", "readonly", "level", "settable", "multiline", "invalid", "url")


def without_ids(text: str) -> str:
    return re.sub(r"^(\t*)\[\d+\] ", r"\1[#] ", text, flags=re.MULTILINE)


def test_nameless_dropped_roles_vanish_and_children_move_up(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    snap = env.reset(pages_server.url("dropped.html"))
    # nav > ul > li > a: the nameless navigation, list and listitems are gone and the links sit
    # directly under the root; div/span/p/strong wrappers and the alt="" image vanish too. A
    # named navigation or listitem, and a nameless group (not a dropped role), are printed.
    assert without_ids(snap.text) == (
        "Tab 0 (current): Dropped roles\n"
        "\n"
        "[#] RootWebArea 'Dropped roles' focused: True\n"
        "\t[#] ListMarker '• '\n"
        "\t[#] link 'Home'\n"
        "\t[#] ListMarker '• '\n"
        "\t[#] link 'Shop'\n"
        "\t[#] main ''\n"
        "\t\t[#] link 'Deep link'\n"
        "\t\t[#] link 'Strong link'\n"
        "\t\t[#] navigation 'Primary'\n"
        "\t\t\t[#] link 'Named nav link'\n"
        "\t\t[#] listitem 'Named item'\n"
        "\t\t\t[#] ListMarker '• '\n"
        "\t\t\t[#] link 'Item link'\n"
        "\t\t[#] group ''\n"
        "\t\t\t[#] link 'Grouped link'"
    )


def test_repeated_static_text_within_three_lines_is_dropped(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    snap = env.reset(pages_server.url("repeated.html"))
    # The second "Alpha beta" and "beta" are within three kept lines of the first; the link's
    # own text repeats its name; the last "Alpha beta" comes four kept lines later and stays.
    assert without_ids(snap.text) == (
        "Tab 0 (current): Repeated text\n"
        "\n"
        "[#] RootWebArea 'Repeated text' focused: True\n"
        "\t[#] StaticText 'Alpha beta'\n"
        "\t[#] link 'Gamma'\n"
        "\t[#] button 'One'\n"
        "\t[#] button 'Two'\n"
        "\t[#] button 'Three'\n"
        "\t[#] StaticText 'Alpha beta'"
    )


def test_names_print_as_repr_prints_them(env: CheckedEnv, pages_server: StaticServer) -> None:
    snap = env.reset(pages_server.url("names.html"))
    lines = without_ids(snap.text).split("\n")
    assert lines[0] == 'Tab 0 (current): Names: "quotes" & glyphs'  # the title is raw, not repr()
    assert lines[2] == "[#] RootWebArea 'Names: \"quotes\" & glyphs' focused: True"
    assert lines[3:] == [
        '\t[#] link "Tony Chachere\'s Spice"',
        "\t[#] link 'Say \"hi\"'",
        "\t[#] link 'It\\'s \"both\"'",
        "\t[#] link '\\ue611 My Cart'",
        "\t[#] link '12\\xa0 Reviews'",
        "\t[#] link 'Quest Lumaflex™ Band · Blue'",
        "\t[#] link 'Back\\\\slash'",
    ]
    # The parsed names decode back to what the page shows.
    shown = [e.text for e in snap.observation.elements if e.role == "link"]
    assert shown[3:5] == ["\ue611 My Cart", "12\xa0 Reviews"]


def test_properties_print_booleans_capitalised_and_skip_ignored_ones(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    snap = env.reset(pages_server.url("properties.html"))
    assert without_ids(snap.text) == (
        "Tab 0 (current): Properties\n"
        "\n"
        "[#] RootWebArea 'Properties' focused: True\n"
        "\t[#] heading 'Heading'\n"
        "\t[#] checkbox 'Subscribe' checked: true\n"
        "\t[#] checkbox 'Unsubscribe' checked: false\n"
        "\t[#] checkbox 'Mixed' checked: mixed\n"
        "\t[#] button 'Disabled button' disabled: True\n"
        "\t[#] textbox 'Email' required: True\n"
        "\t[#] textbox 'Nickname' required: False\n"
        "\t[#] button 'Menu' expanded: False\n"
        "\t[#] button 'Bold' pressed: true\n"
        "\t[#] slider 'Volume' orientation: horizontal valuemin: 0 valuemax: 10 valuetext: "
    )
    props = [name for element in snap.observation.elements for name, _ in element.properties]
    assert not set(props) & set(IGNORED)


def test_tab_header_lists_every_tab_and_marks_the_current_one(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    env.reset(pages_server.url("names.html"))
    env.step("new_tab")
    result = env.step(f"goto [{pages_server.url('properties.html')}]")
    assert result.snapshot.text.startswith(
        'Tab 0: Names: "quotes" & glyphs | Tab 1 (current): Properties\n\n'
    )
    back = env.step("tab_focus [0]").snapshot
    assert back.text.startswith('Tab 0 (current): Names: "quotes" & glyphs | Tab 1: Properties\n\n')
    assert back.observation.roots[0].name == 'Names: "quotes" & glyphs'
