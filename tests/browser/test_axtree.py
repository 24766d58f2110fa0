"""The CDP -> WebArena text function on hand-made CDP node lists (no browser).

The first test rebuilds the verified rendering example of
``../shared/reference/webarena-conventions.md`` 1.8 (produced there by running WebArena's own
processor on a synthetic tree) and expects exactly that text.
"""

from __future__ import annotations

from typing import Any

from browser_env.axtree import (
    adapt_chromium_nodes,
    clean_accessibility_tree,
    dedupe_nodes,
    parse_accessibility_tree,
    render_observation,
    tab_header,
)
from common.observation import Element, parse_observation


def prop(name: str, value: Any, kind: str = "booleanOrUndefined") -> dict[str, Any]:
    return {"name": name, "value": {"type": kind, "value": value}}


def node(
    node_id: str,
    role: str | None,
    name: str | None = None,
    children: tuple[str, ...] = (),
    props: tuple[dict[str, Any], ...] = (),
    backend: int | None = -1,
) -> dict[str, Any]:
    """A CDP AXNode as getFullAXTree returns it; ``backend=-1`` means "the node id as a number"."""
    out: dict[str, Any] = {"nodeId": node_id, "ignored": False, "childIds": list(children)}
    if role is not None:
        out["role"] = {"type": "role", "value": role}
    if name is not None:
        out["name"] = {"type": "computedString", "value": name}
    out["properties"] = list(props)
    if backend is not None:
        out["backendDOMNodeId"] = int(node_id) if backend == -1 else backend
    return out


def tree_of(nodes: list[dict[str, Any]]) -> str:
    return parse_accessibility_tree(nodes)[0]


def test_reference_example_renders_exactly() -> None:
    nodes = [
        node(
            "1",
            "RootWebArea",
            "One Stop Market",
            ("2", "3", "9"),
            (prop("focusable", True), prop("focused", True)),
        ),
        node("2", "generic", "", ("4", "5")),
        node("4", "link", "My Account", ("6",), (prop("focusable", True),)),
        node("6", "StaticText", "My Account"),
        node("5", "link", "\ue611 My Cart", (), (prop("focusable", True),)),
        node(
            "3",
            "combobox",
            "\ue615 Search",
            (),
            (
                prop("invalid", "false", "token"),
                prop("focusable", True),
                prop("editable", "plaintext", "token"),
                prop("settable", True),
                prop("autocomplete", "both", "token"),
                prop("hasPopup", "listbox", "token"),
                prop("required", False, "boolean"),
                prop("expanded", False),
            ),
        ),
        node("9", "main", "", ("10", "11", "12")),
        node("10", "link", "Tony Chachere's More Spice"),
        node("11", "StaticText", "$19.99\xa0"),
        node("12", "checkbox", "Use system value", (), (prop("checked", "true", "tristate"),)),
    ]
    text, infos = render_observation(nodes, ["One Stop Market", "Gitlab"], current=0)
    assert text == (
        "Tab 0 (current): One Stop Market | Tab 1: Gitlab\n"
        "\n"
        "[1] RootWebArea 'One Stop Market' focused: True\n"
        "\t[4] link 'My Account'\n"
        "\t[5] link '\\ue611 My Cart'\n"
        "\t[3] combobox '\\ue615 Search' autocomplete: both hasPopup: listbox required: False"
        " expanded: False\n"
        "\t[9] main ''\n"
        '\t\t[10] link "Tony Chachere\'s More Spice"\n'
        "\t\t[11] StaticText '$19.99\\xa0'\n"
        "\t\t[12] checkbox 'Use system value' checked: true"
    )
    # The removed StaticText stays addressable, as in WebArena's obs_nodes_info; the generic does not.
    assert infos["6"].text == "[6] StaticText 'My Account'" and infos["4"].backend_id == 4
    assert "2" not in infos
    parsed = parse_observation(text)
    assert parsed.render() == text and all(isinstance(x, Element) for x in parsed.lines)


def test_nameless_dropped_roles_vanish_and_their_children_move_up() -> None:
    for role in ("generic", "img", "list", "strong", "paragraph", "banner", "navigation", "Section",
                 "LabelText", "Legend", "listitem"):  # fmt: skip
        nodes = [
            node("1", "RootWebArea", "Page", ("2",)),
            node("2", role, " \t", ("3",)),  # whitespace-only counts as no name
            node("3", "link", "Inside"),
        ]
        assert tree_of(nodes) == "[1] RootWebArea 'Page'\n\t[3] link 'Inside'", role


def test_nameless_nodes_of_other_roles_and_named_dropped_roles_are_printed() -> None:
    nodes = [
        node("1", "RootWebArea", "Page", ("2", "4", "6")),
        node("2", "main", "", ("3",)),
        node("3", "button", ""),
        node("4", "navigation", "Primary", ("5",)),
        node("5", "link", "Home"),
        node("6", "generic", "", ("7",), (prop("live", "polite", "token"),)),  # has a kept property
        node("7", "StaticText", "Saved"),
    ]
    assert tree_of(nodes) == (
        "[1] RootWebArea 'Page'\n"
        "\t[2] main ''\n"
        "\t\t[3] button ''\n"
        "\t[4] navigation 'Primary'\n"
        "\t\t[5] link 'Home'\n"
        "\t[6] generic '' live: polite\n"
        "\t\t[7] StaticText 'Saved'"
    )


def test_nameless_listitem_is_dropped_even_with_properties() -> None:
    nodes = [
        node("1", "RootWebArea", "Page", ("2",)),
        node("2", "listitem", "", ("3",), (prop("selected", False),)),
        node("3", "link", "Item"),
    ]
    assert tree_of(nodes) == "[1] RootWebArea 'Page'\n\t[3] link 'Item'"


def test_nodes_without_name_or_role_are_skipped_and_missing_children_ignored() -> None:
    ignored = {
        "nodeId": "2",
        "ignored": True,
        "role": {"type": "role", "value": "none"},
        "childIds": ["3", "99"],
    }
    nodes = [node("1", "RootWebArea", "Page", ("2",)), ignored, node("3", "link", "Deep")]
    assert tree_of(nodes) == "[1] RootWebArea 'Page'\n\t[3] link 'Deep'"


def test_node_without_dom_node_is_printed_but_does_not_indent_its_children() -> None:
    """WebArena's quirk: the KeyError on backendDOMNodeId comes after the line was appended."""
    nodes = [
        node("1", "RootWebArea", "Page", ("2",)),
        node("2", "group", "Virtual", ("3",), backend=None),
        node("3", "link", "Child"),
    ]
    text, infos = parse_accessibility_tree(nodes)
    assert text == "[1] RootWebArea 'Page'\n\t[2] group 'Virtual'\n\t[3] link 'Child'"
    assert "2" not in infos and "3" in infos


def test_property_values_print_as_python_str() -> None:
    nodes = [
        node(
            "1",
            "RootWebArea",
            "Page",
            ("2", "3"),
            (prop("focused", True), prop("busy", False), prop("focusable", True)),
        ),
        node(
            "2",
            "slider",
            "Volume",
            (),
            (
                prop("valuemin", 0, "number"),
                prop("valuemax", 2.5, "number"),
                prop("valuetext", "", "string"),
                {"name": "controls", "value": {"type": "idrefList", "relatedNodes": []}},  # no value: skipped
            ),
        ),
        node("3", "checkbox", "Mixed", (), (prop("checked", "mixed", "tristate"), prop("disabled", True))),
    ]
    assert tree_of(nodes) == (
        "[1] RootWebArea 'Page' focused: True busy: False\n"
        "\t[2] slider 'Volume' valuemin: 0 valuemax: 2.5 valuetext: \n"
        "\t[3] checkbox 'Mixed' checked: mixed disabled: True"
    )


def test_every_ignored_property_is_left_out() -> None:
    ignored = ("focusable", "editable", "readonly", "level", "settable", "multiline", "invalid")
    nodes = [
        node(
            "1",
            "textbox",
            "Notes",
            (),
            (*(prop(name, True) for name in ignored), prop("required", False)),
        )
    ]
    assert tree_of(nodes) == "[1] textbox 'Notes' required: False"


def test_names_print_as_repr() -> None:
    names = [
        "Tony's",
        'Say "hi"',
        'It\'s "both"',
        "\ue611 Cart",
        "12\xa0 Reviews",
        "Lumaflex™ · x",
        "a\nb",
        "b\\s",
    ]
    nodes = [node("1", "RootWebArea", "Page", tuple(str(i) for i in range(2, 2 + len(names))))]
    nodes += [node(str(i), "link", name) for i, name in enumerate(names, start=2)]
    lines = tree_of(nodes).split("\n")[1:]
    assert lines == [
        '\t[2] link "Tony\'s"',
        "\t[3] link 'Say \"hi\"'",
        "\t[4] link 'It\\'s \"both\"'",
        "\t[5] link '\\ue611 Cart'",
        "\t[6] link '12\\xa0 Reviews'",
        "\t[7] link 'Lumaflex™ · x'",
        "\t[8] link 'a\\nb'",
        "\t[9] link 'b\\\\s'",
    ]


def test_static_text_repeated_within_three_kept_lines_is_dropped() -> None:
    tree = "\n".join(
        [
            "[1] RootWebArea 'Page'",
            "\t[2] StaticText 'Alpha beta'",
            "\t[3] StaticText 'Alpha beta'",  # same as the line above: dropped
            "\t[4] link 'Gamma'",
            "\t\t[5] StaticText 'Gamma'",  # its link's name: dropped
            "\t[6] StaticText 'beta'",  # inside 'Alpha beta', two kept lines up: dropped
            "\t[7] button 'One'",
            "\t[8] button 'Two'",
            "\t[9] button 'Three'",
            "\t[10] StaticText 'Alpha beta'",  # last seen four kept lines up: kept
            "\t[11] StaticText ''",  # empty: dropped
        ]
    )
    assert clean_accessibility_tree(tree) == "\n".join(
        [
            "[1] RootWebArea 'Page'",
            "\t[2] StaticText 'Alpha beta'",
            "\t[4] link 'Gamma'",
            "\t[7] button 'One'",
            "\t[8] button 'Two'",
            "\t[9] button 'Three'",
            "\t[10] StaticText 'Alpha beta'",
        ]
    )


def test_any_line_mentioning_statictext_that_is_not_one_is_dropped() -> None:
    """WebArena's check is a case-insensitive substring test before the regex."""
    tree = "[1] RootWebArea 'Page'\n\t[2] link 'About statictext'\n\t[3] link 'Other'"
    assert clean_accessibility_tree(tree) == "[1] RootWebArea 'Page'\n\t[3] link 'Other'"


def test_tab_header_and_its_exception_path() -> None:
    assert tab_header(["Only"], 0) == "Tab 0 (current): Only"
    assert tab_header(["A", "B", "C"], 1) == "Tab 0: A | Tab 1 (current): B | Tab 2: C"
    assert tab_header(None, 0, n_tabs=2) == "Tab {idx} | Tab {idx}"


def test_duplicate_node_ids_keep_the_first() -> None:
    nodes = [
        node("1", "RootWebArea", "Page", ("2",)),
        node("2", "link", "First"),
        node("2", "link", "Second"),
    ]
    assert [n["name"]["value"] for n in dedupe_nodes(nodes)] == ["Page", "First"]
    assert tree_of(dedupe_nodes(nodes)) == "[1] RootWebArea 'Page'\n\t[2] link 'First'"


def test_newer_chromium_additions_are_removed() -> None:
    inline = node("-1000000003", "InlineTextBox", "Home", backend=None)
    nodes = [
        node(
            "1",
            "RootWebArea",
            "Page",
            ("2", "4"),
            (prop("focused", True), prop("url", "http://x/", "string")),
        ),
        node("2", "link", "Home", ("3",), (prop("url", "http://x/home", "string"),)),
        node("3", "StaticText", "Home", ("-1000000003",)),
        inline,
        node("4", "image", "", ("5",)),  # Chromium >= 119's name for img: nameless, so dropped
        node("5", "image", "Logo"),
    ]
    adapted = adapt_chromium_nodes(nodes)
    assert "-1000000003" not in {n["nodeId"] for n in adapted}
    assert nodes[1]["properties"][0]["name"] == "url"  # the input is not modified
    text, _ = render_observation(nodes, ["Page"], 0)
    assert text == (
        "Tab 0 (current): Page\n\n[1] RootWebArea 'Page' focused: True\n\t[2] link 'Home'\n\t[5] img 'Logo'"
    )


# --- Chromium 156 parity and WebArena's viewport filter (pure; the real-page checks are in
# tests/browser/test_webarena_conformance.py) ---------------------------------------------------


def test_viewport_ratio_keeps_webarenas_operator_precedence() -> None:
    from browser_env.axtree import viewport_ratio

    # half of a 100x100 box on screen: overlap 100*50 = 5000, then / 100 * 100 -> 5000, not 0.5
    assert viewport_ratio(0, 670, 100, 100, 1280, 720) == 5000
    assert viewport_ratio(0, 800, 100, 100, 1280, 720) == 0


def test_filter_viewport_splices_children_of_dropped_nodes_into_their_place() -> None:
    from browser_env.axtree import filter_viewport

    nodes = [
        {"nodeId": "1", "role": {"value": "RootWebArea"}, "childIds": ["2", "5"]},
        {"nodeId": "2", "parentId": "1", "role": {"value": "generic"}, "childIds": ["3", "4"]},
        {"nodeId": "3", "parentId": "2", "role": {"value": "link"}, "childIds": []},
        {"nodeId": "4", "parentId": "2", "role": {"value": "link"}, "childIds": []},
        {"nodeId": "5", "parentId": "1", "role": {"value": "button"}, "childIds": []},
    ]
    bounds = {"1": [0, 0, 10, 10], "2": None, "3": [0, 0, 50, 20], "4": [0, 900, 50, 20], "5": [0, 0, 0, 9]}
    kept = filter_viewport(nodes, bounds, (1280, 720))
    assert [n["nodeId"] for n in kept] == ["1", "3"]
    # 2 (no box) gives its place to 3 and 4; 4 (below the fold) and 5 (zero width) go too
    assert kept[0]["childIds"] == ["3"]
    assert kept[1]["parentId"] == "1"
    assert nodes[0]["childIds"] == ["2", "5"]  # the input is untouched


def test_adapt_maps_section_header_footer_and_details_groups_only() -> None:
    nodes = [
        {"nodeId": "1", "role": {"value": "sectionheader"}, "childIds": ["2"]},
        {"nodeId": "2", "role": {"value": "InlineTextBox"}},
        {"nodeId": "3", "role": {"value": "sectionfooter"}},
        {"nodeId": "4", "role": {"value": "group"}, "chromeRole": {"type": "internalRole", "value": 34}},
        {"nodeId": "5", "role": {"value": "group"}, "chromeRole": {"type": "internalRole", "value": 93}},
    ]
    adapted = adapt_chromium_nodes(nodes)
    assert [(n["nodeId"], n["role"]["value"]) for n in adapted] == [
        ("1", "HeaderAsNonLandmark"),
        ("3", "FooterAsNonLandmark"),
        ("4", "Details"),
        ("5", "group"),
    ]
    assert adapted[0]["childIds"] == []  # the dropped InlineTextBox leaves its parent's children
