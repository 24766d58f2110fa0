"""Every real WebArena page parses and renders back byte for byte.

A parser that recognised nothing would render any text back unchanged too (every line kept as raw
text), so each round trip here also checks the structure the text parsed into.
"""

from __future__ import annotations

from collections import Counter

from common.observation import Element, parse_observation

from .conftest import INITIAL_STATES, REDDIT_VARIANTS, TRANSITIONS, WRAPPED_FILES, Page


def test_the_walk_covers_every_whole_page(whole_pages: list[Page]) -> None:
    kinds = Counter(p.label.split("[")[0] for p in whole_pages)
    assert kinds == {
        "initial_states": INITIAL_STATES,
        "reddit_variants": REDDIT_VARIANTS,
        "transitions": 2 * TRANSITIONS,
    }


def test_whole_pages_render_byte_for_byte(whole_pages: list[Page]) -> None:
    for page in whole_pages:
        obs = parse_observation(page.text)
        assert obs.render() == page.text, page.label
        # ...from elements: every tree line was recognised, and each element gives its line back
        tree = page.text.partition("\n\n")[2].split("\n")
        assert obs.lines == obs.elements and len(obs.elements) == len(tree), page.label
        assert ["\t" * el.depth + el.line for el in obs.elements] == tree, page.label
        assert all(el.id and el.role for el in obs.elements), page.label


def test_whole_pages_parse_into_header_and_one_tree(whole_pages: list[Page]) -> None:
    for page in whole_pages:
        header, _, tree = page.text.partition("\n\n")
        obs = parse_observation(page.text)
        assert obs.tabs == header and obs.separator == "\n\n", page.label
        # WebArena's whole pages have no line outside the element grammar.
        assert obs.lines == obs.elements and len(obs.elements) == len(tree.split("\n")), page.label
        (root,) = obs.roots
        assert (root.role, root.depth, root.parent) == ("RootWebArea", 0, None), page.label
        for el in obs.elements[1:]:
            assert el.parent is not None and el.depth == el.parent.depth + 1, (page.label, el)
            assert el in el.parent.children


def test_names_are_python_repr_output(whole_pages: list[Page]) -> None:
    """name is the text between the quotes, so repr() of the decoded text gives the quoted name
    back: single quotes normally, double quotes exactly when the name holds a single quote, and
    escape text (\\ue611, \\xa0) decoded. The one exception is in the data, not the parser: some
    names of the WebSynthesis captures hold a raw NBSP (HTML-unescaped after repr()), which
    repr() would have written as escape text."""
    quotes, raw_nbsp, escapes = Counter(), 0, 0
    for page in whole_pages:
        for el in parse_observation(page.text).elements:
            quoted = f"{el.quote}{el.name}{el.quote}"
            if any(not c.isprintable() for c in el.name):
                assert {c for c in el.name if not c.isprintable()} == {"\xa0"}, (page.label, el)
                raw_nbsp += 1
                assert repr(el.text) == quoted.replace("\xa0", "\\xa0"), (page.label, el)
            else:
                assert repr(el.text) == quoted, (page.label, el)
            escapes += "\\u" in el.name or "\\x" in el.name
            quotes[el.quote] += 1
    assert quotes["'"] > 0 and quotes['"'] > 0 and escapes > 0
    assert 0 < raw_nbsp < 50


def test_properties_parse_to_the_same_line(whole_pages: list[Page]) -> None:
    """Rebuilding each line from id, role, name and properties gives the line as written."""
    seen = Counter()
    for page in whole_pages:
        for el in parse_observation(page.text).elements:
            rebuilt = Element(el.id, el.role, el.name, list(el.properties), quote=el.quote)
            assert rebuilt.line == el.line, (page.label, el)
            seen.update(k for k, _ in el.properties)
    # Values with spaces and empty values are among them.
    assert seen["relevant"] > 0 and seen["valuetext"] > 0 and seen["required"] > 0


def test_wrapped_pages_cover_every_observation_file(wrapped_pages: dict[str, list[str]]) -> None:
    assert {name: len(pages) for name, pages in wrapped_pages.items()} == WRAPPED_FILES


# observations/*.txt whose wrapper cut the page's last line short (test_lines_cut_short_...)
CUT_SHORT = {
    "webagents-step__create_project__example0.txt",
    "webagents-step__find_customer_review__example0.txt",
    "webagents-step__search_issues__example1.txt",
}


def test_wrapped_pages_render_unchanged(wrapped_pages: dict[str, list[str]]) -> None:
    for name, pages in wrapped_pages.items():
        for text in pages:
            obs = parse_observation(text)
            assert obs.render() == text, name
            assert obs.tabs == text.split("\n", 1)[0] and obs.tabs.startswith("Tab 0 (current): ")
            assert len(obs.lines) == len(text.split("\n")) - obs.separator.count("\n"), name
            # every line is an element but the one a wrapper cut short, and is its own line again
            raw = len(obs.lines) - len(obs.elements)
            assert raw == (1 if name in CUT_SHORT else 0) and len(obs.elements) > 10, name
            tree = text.split("\n")[-len(obs.lines) :]
            assert ["\t" * el.depth + el.line for el in obs.elements] == [
                line for line, item in zip(tree, obs.lines, strict=True) if isinstance(item, Element)
            ], name


def test_page_starting_below_the_root_is_a_partial_tree(wrapped_pages: dict[str, list[str]]) -> None:
    (text,) = wrapped_pages["webagents-step__find_customer_review__example0.txt"]
    obs = parse_observation(text)
    assert obs.separator == "\n"  # the wrapper dropped the blank line after the header
    (root,) = obs.roots
    assert (root.id, root.role, root.depth) == ("1992", "table", 2)
    assert [c.role for c in root.children][:2] == ["row", "row"]
    assert obs.get("2780").parent.id == "2759"  # gridcell under its row, two levels under table


def test_lines_cut_short_stay_as_raw_text(wrapped_pages: dict[str, list[str]]) -> None:
    """The wrappers cut the page mid-line; that last line is kept verbatim but is no element."""
    cut = {
        "webagents-step__create_project__example0.txt": ("\t\t[6122] ", "6122"),
        "webagents-step__find_customer_review__example0.txt": ("\t\t\t\t[2795] gridcell ", "2795"),
        "webagents-step__search_issues__example1.txt": ("\t\t\t[5321]", "5321"),
    }
    for name, pages in wrapped_pages.items():
        for text in pages:
            obs = parse_observation(text)
            raw = [x for x in obs.lines if isinstance(x, str)]
            if name in cut:
                line, element_id = cut[name]
                assert raw == [line] and obs.lines[-1] == line, name
                assert element_id not in obs
            else:
                assert raw == [], name


# text -> (tabs, elements as (id, role, depth, parent id, properties), raw lines)
ODD_TEXTS: dict[str, tuple[str, list[tuple[str, str, int, str | None, list[tuple[str, str]]]], list[str]]] = {
    "": ("", [], []),
    "\n": ("", [], ["", ""]),
    "Tab 0 (current): Only a header": ("Tab 0 (current): Only a header", [], []),
    "Tab 0 (current): x\n\n": ("Tab 0 (current): x", [], []),
    "Tab 0: A | Tab 1 (current): B\n\n[1] RootWebArea 'B' focused: True\n": (
        "Tab 0: A | Tab 1 (current): B",
        [("1", "RootWebArea", 0, None, [("focused", "True")])],
        [""],
    ),
    "[1] RootWebArea 'no header'\n\tsome wrapped text\n\t[2] link 'a'  \r": (
        "",
        [("1", "RootWebArea", 0, None, [])],
        ["\tsome wrapped text", "\t[2] link 'a'  \r"],  # trailing "  \r" is no property
    ),
    "Tab {idx} | Tab {idx}\n\n[4] RootWebArea ''": (
        "Tab {idx} | Tab {idx}",
        [("4", "RootWebArea", 0, None, [])],
        [],
    ),
    "\t\t[7] row ''\n\t\t\t[8] gridcell 'x' required: False\n[9] link 'back at depth 0'": (
        "",
        [
            ("7", "row", 2, None, []),
            ("8", "gridcell", 3, "7", [("required", "False")]),
            ("9", "link", 0, None, []),
        ],
        [],
    ),
    "[3] link 'bad props' nonsense here\n[3] link 'duplicate id'": (
        "",
        [("3", "link", 0, None, [])],
        ["[3] link 'bad props' nonsense here"],
    ),
}


def test_odd_text_round_trips() -> None:
    for text, (tabs, elements, raw) in ODD_TEXTS.items():
        obs = parse_observation(text)
        assert obs.render() == text, repr(text)
        assert obs.tabs == tabs, repr(text)
        parsed = [
            (el.id, el.role, el.depth, el.parent.id if el.parent else None, list(el.properties))
            for el in obs.elements
        ]
        assert parsed == elements, repr(text)
        assert [x for x in obs.lines if isinstance(x, str)] == raw, repr(text)
