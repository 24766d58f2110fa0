"""Element lookup, element fields, interactivity and the tab header."""

from __future__ import annotations

import pytest

from common.observation import INTERACTIVE_ROLES, Element, Observation, Tab, parse_line, parse_observation

from .conftest import Page

PAGE = (
    "Tab 0: Exercise page | Tab 1 (current): One Stop Market\n\n"
    "[1] RootWebArea 'One Stop Market' focused: True\n"
    "\t[4] link 'My Account'\n"
    "\t[5] link '\\ue611 My Cart'\n"
    "\t[3] combobox '\\ue615 Search' autocomplete: both hasPopup: listbox required: False expanded: False\n"
    "\t[9] main ''\n"
    '\t\t[10] link "Tony Chachere\'s More Spice"\n'
    "\t\t[11] StaticText '$19.99\\xa0'\n"
    "\t\t[12] checkbox 'Use system value' checked: true\n"
    "\t\t[13] heading 'Reviews'\n"
    "\t\t[14] spinbutton 'Qty' valuemin: 0 valuemax: 0 valuetext: "
)


def test_lookup_by_id() -> None:
    obs = parse_observation(PAGE)
    cart = obs.get("5")
    assert cart is not None and cart.role == "link" and cart.name == "\\ue611 My Cart"
    assert obs.get(5) is cart and "5" in obs and 5 in obs
    assert obs.get("6") is None and "6" not in obs and None not in obs
    assert [e.id for e in obs.get("9").children] == ["10", "11", "12", "13", "14"]
    assert obs.get("11").parent is obs.get("9") and obs.get("9").parent is obs.get("1")
    assert [a.id for a in obs.get("12").ancestors()] == ["9", "1"]


def test_element_fields() -> None:
    obs = parse_observation(PAGE)
    combo = obs.get("3")
    assert combo.properties == [
        ("autocomplete", "both"),
        ("hasPopup", "listbox"),
        ("required", "False"),
        ("expanded", "False"),
    ]
    assert combo.prop("expanded") == "False" and combo.prop("focused") is None
    assert combo.depth == 1 and combo.line.startswith("[3] combobox")
    # name as written; text decoded
    assert obs.get("5").text == "\ue611 My Cart"
    assert obs.get("11").name == "$19.99\\xa0" and obs.get("11").text == "$19.99\xa0"
    assert (obs.get("10").quote, obs.get("10").text) == ('"', "Tony Chachere's More Spice")
    # an empty value keeps its trailing space
    assert obs.get("14").properties[-1] == ("valuetext", "")
    # WebArena's "click [id] where [id] is ..." description
    assert obs.get("12").description == "checkbox 'Use system value' checked: true"


def test_element_built_in_code_renders_in_webarena_form() -> None:
    el = Element("7", "button", "Search", [("disabled", "True")])
    assert el.line == "[7] button 'Search' disabled: True"
    assert parse_line(el.line).properties == [("disabled", "True")]
    quoted = Element("8", "link", "Tony's", quote='"')
    assert quoted.line == '[8] link "Tony\'s"' and quoted.text == "Tony's"


@pytest.mark.parametrize(
    "line",
    [
        "[12] link",  # no name
        "[12] link 'unclosed",
        "[x] link 'a'",  # ids are digits
        "  [12] link 'a'",  # spaces are not indentation
        "[12] link 'a' notaproperty: x",
        "[12] link 'a'trailing",
        "plain wrapped text",
        "",
    ],
)
def test_lines_outside_the_grammar_are_not_elements(line: str) -> None:
    assert parse_line(line) is None
    obs = parse_observation(f"[1] RootWebArea 'x'\n{line}\n\t[2] link 'y'")
    assert obs.lines[1] == line and [e.id for e in obs.elements] == ["1", "2"]
    assert obs.get("2").parent is obs.get("1")  # a raw line does not break the tree


def test_interactive_elements() -> None:
    obs = parse_observation(PAGE)
    assert [e.id for e in obs.interactive_elements()] == ["4", "5", "3", "10", "12", "14"]
    assert not obs.get("11").interactive and not obs.get("13").interactive and not obs.get("9").interactive


def test_interactive_roles_on_a_real_menu(whole_pages: list[Page]) -> None:
    """The SALES submenu that opens in the real transition: its links are interactive, the menus
    and the generic wrapper that hold them are not."""
    page = next(p for p in whole_pages if p.label == "transitions[1].next_state_acctree")
    obs = parse_observation(page.text)
    wrapper = obs.get("71")
    sub = [e for e in obs.elements if wrapper in e.ancestors()]
    assert [e.id for e in sub if e.interactive] == ["94", "435", "436", "437", "438", "439", "440", "441"]
    assert {e.role for e in sub if not e.interactive} == {"menu"} and not wrapper.interactive
    roles = {e.role for p in whole_pages for e in parse_observation(p.text).interactive_elements()}
    assert roles <= INTERACTIVE_ROLES
    assert {"link", "button", "textbox", "combobox", "checkbox", "menuitem", "tab"} <= roles
    assert not {"StaticText", "heading", "generic", "gridcell", "row"} & roles


def test_tab_header() -> None:
    obs = parse_observation(PAGE)
    assert obs.tabs == "Tab 0: Exercise page | Tab 1 (current): One Stop Market"
    assert obs.tab_list == [Tab(0, "Exercise page", False), Tab(1, "One Stop Market", True)]
    assert obs.title == "One Stop Market"
    fallback = parse_observation("Tab {idx} | Tab {idx}\n\n[1] RootWebArea 'Gone'")
    assert fallback.tab_list == [Tab(None, "", False), Tab(None, "", False)]
    assert fallback.title == "Gone"
    bare = parse_observation("[1] RootWebArea 'No header'\n\t[2] link 'a'")
    assert (bare.tabs, bare.separator, bare.tab_list, bare.title) == ("", "", [], "No header")
    titled = parse_observation("Tab 0 (current): A | B | Tab 1: C\n\n[1] RootWebArea 'A | B'")
    assert [t.title for t in titled.tab_list] == ["A | B", "C"]  # " | " inside a title stays


def test_observations_compare_by_text() -> None:
    assert parse_observation(PAGE) == parse_observation(PAGE)
    assert parse_observation(PAGE) != parse_observation(PAGE.replace("Qty", "Quantity"))
    assert str(parse_observation(PAGE)) == PAGE
    built = Observation("Tab 0 (current): x", "\n\n", [Element("1", "RootWebArea", "x")])
    assert built.render() == "Tab 0 (current): x\n\n[1] RootWebArea 'x'"
    assert built.roots == built.elements


def test_non_string_input_is_refused() -> None:
    with pytest.raises(ValueError, match="must be a string"):
        parse_observation(b"[1] RootWebArea 'x'")  # type: ignore[arg-type]
