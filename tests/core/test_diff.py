"""Diff of two pages by content and position, never by id, checked on the real transitions.

Within one document CDP ids are stable (an in-page action such as a tab click or opening a menu
keeps every id), so on those transitions the ids give an independent ground truth that the diff,
which never looks at ids, must reproduce. After a navigation the ids are all new, and the diff
must still match the page chrome that did not change.
"""

from __future__ import annotations

import random
import re

import pytest

from common.observation import Element, Observation, ObservationDiff, diff_observations, parse_observation

from .conftest import Page


def _renumber(text: str, seed: int) -> str:
    """The same page with every id replaced (a bijection), as after a reload."""
    ids = sorted(set(re.findall(r"^\t*\[(\d+)\] ", text, re.M)), key=int)
    fresh = random.Random(seed).sample(range(10_000, 99_999), len(ids))
    mapping = dict(zip(ids, map(str, fresh), strict=True))
    return re.sub(r"^(\t*)\[(\d+)\] ", lambda m: f"{m[1]}[{mapping[m[2]]}] ", text, flags=re.M)


def _id_oracle(before: Observation, after: Observation) -> dict[str, set]:
    a = {e.id: (e.depth, e.line) for e in before.elements}
    b = {e.id: (e.depth, e.line) for e in after.elements}
    shared = a.keys() & b.keys()
    return {
        "added": b.keys() - a.keys(),
        "removed": a.keys() - b.keys(),
        "changed": {i for i in shared if a[i] != b[i]},
        "unchanged": {i for i in shared if a[i] == b[i]},
    }


def _by_id(diff: ObservationDiff) -> dict[str, set]:
    for x, y in diff.changed + diff.unchanged:
        assert x.id == y.id, (x, y)  # paired with the element the ids say it is
    return {
        "added": {e.id for e in diff.added},
        "removed": {e.id for e in diff.removed},
        "changed": {x.id for x, _ in diff.changed},
        "unchanged": {x.id for x, _ in diff.unchanged},
    }


def _in_page(transitions: list[dict]) -> list[tuple[int, Observation, Observation]]:
    out = []
    for i, t in enumerate(transitions):
        before, after = parse_observation(t["observation"]), parse_observation(t["next_state_acctree"])
        if before.tabs == after.tabs:
            out.append((i, before, after))
    return out


def test_in_page_transitions_match_the_id_ground_truth(transitions: list[dict]) -> None:
    cases = _in_page(transitions)
    assert len(cases) == 8
    for i, before, after in cases:
        diff = diff_observations(before, after)
        assert _by_id(diff) == _id_oracle(before, after), f"transition {i}"
        assert not diff.tabs_changed


def test_in_page_diff_does_not_depend_on_ids(transitions: list[dict]) -> None:
    for i, before, after in _in_page(transitions):
        plain = diff_observations(before, after)
        churned = diff_observations(before, _renumber(after.render(), seed=i))
        assert [e.line.split("] ", 1)[1] for e in churned.added] == [
            e.line.split("] ", 1)[1] for e in plain.added
        ]
        assert [e.id for e in churned.removed] == [e.id for e in plain.removed]
        assert [x.id for x, _ in churned.changed] == [x.id for x, _ in plain.changed]
        assert len(churned.unchanged) == len(plain.unchanged)


def test_tab_click_reports_the_one_element_that_changed(transitions: list[dict]) -> None:
    """WMA's shipped TaO annotation marks all 163 lines of this page "updated"."""
    t = transitions[0]
    assert t["current_action"].startswith("click [1121] where [1121] is tab")
    diff = diff_observations(t["observation"], t["next_state_acctree"])
    assert (diff.added, diff.removed) == ([], [])
    ((x, y),) = diff.changed
    assert x.role == y.role == "link" and x.name == y.name and x.name.endswith("Bestsellers")
    assert (x.prop("focused"), y.prop("focused")) == (None, "True")
    assert len(diff.unchanged) == 162 and bool(diff)


def test_opening_the_sales_menu_adds_its_items(transitions: list[dict]) -> None:
    t = transitions[1]
    assert t["current_action"].startswith("click [12] where [12] is link '\\ue60b SALES'")
    diff = diff_observations(t["observation"], t["next_state_acctree"])
    links = [e.text for e in diff.added if e.role == "link"]
    assert links[1:] == [
        "Orders", "Invoices", "Shipments", "Credit Memos", "Billing Agreements", "Transactions",
        "Braintree Virtual Terminal",
    ]  # fmt: skip
    assert len(diff.added) == 11 and diff.removed == []
    assert [(x.line, y.line) for x, y in diff.changed] == [
        ("[12] link '\\ue60b SALES'", "[12] link '\\ue60b SALES' focused: True")
    ]
    # closing it again (transition 2) is the mirror image
    back = diff_observations(transitions[2]["observation"], transitions[2]["next_state_acctree"])
    assert [e.line for e in back.removed] == [e.line for e in diff.added] and back.added == []


def _menubar_items(obs: Observation) -> list[Element]:
    (bar,) = [e for e in obs.elements if e.role == "menubar"]
    return bar.children


@pytest.mark.parametrize("index", [3, 9])
def test_navigation_still_matches_the_unchanged_chrome(transitions: list[dict], index: int) -> None:
    """A navigation re-assigns every id, yet the admin menu bar is the same menu bar."""
    t = transitions[index]
    before, after = parse_observation(t["observation"]), parse_observation(t["next_state_acctree"])
    assert not {e.id for e in before.elements} & {e.id for e in after.elements}
    diff = diff_observations(before, after)
    assert diff.tabs_changed
    pairs = {id(x): y for x, y in diff.changed + diff.unchanged}
    after_bar = {e.name: e for e in _menubar_items(after)}
    for item in _menubar_items(before):
        if item.name in after_bar:
            assert pairs.get(id(item)) is after_bar[item.name], item
    matched_ids_equal = [x.id == y.id for x, y in diff.changed + diff.unchanged]
    assert matched_ids_equal and not any(matched_ids_equal)
    assert len(diff.unchanged) >= len(_menubar_items(before))


def test_identical_and_renumbered_pages_have_no_diff(whole_pages: list[Page]) -> None:
    for n, page in enumerate(whole_pages):
        obs = parse_observation(page.text)
        churned = parse_observation(_renumber(page.text, seed=n))
        assert churned.render() != page.text and len(churned.elements) == len(obs.elements)
        for other in (obs, churned):
            diff = diff_observations(obs, other)
            assert not diff, page.label
            assert [y.line.split("] ", 1)[1] for _, y in diff.unchanged] == [
                e.line.split("] ", 1)[1] for e in obs.elements
            ]


BASE = (
    "Tab 0 (current): Cart\n\n"
    "[1] RootWebArea 'Cart' focused: True\n"
    "\t[2] link '\\ue611 My Cart'\n"
    "\t\t[3] StaticText '2'\n"
    "\t[4] button 'Checkout' disabled: True\n"
    "\t[5] main ''\n"
    "\t\t[6] link 'Item A'\n"
    "\t\t[7] link 'Item B'"
)


def test_name_change_property_change_insertion_and_move() -> None:
    after = (
        BASE.replace("[3] StaticText '2'", "[30] StaticText '3'")  # a counter: name changed
        .replace("disabled: True", "disabled: False")  # a property changed
        .replace("\t\t[6] link 'Item A'\n", "\t\t[6] link 'Item A'\n\t\t[8] link 'Item C'\n")  # inserted
        .replace("\t\t[7] link 'Item B'", "\t[7] link 'Item B'")  # moved up one level
    )
    diff = diff_observations(BASE, after)
    assert [(x.line, y.line) for x, y in diff.changed] == [
        ("[3] StaticText '2'", "[30] StaticText '3'"),
        ("[4] button 'Checkout' disabled: True", "[4] button 'Checkout' disabled: False"),
        ("[7] link 'Item B'", "[7] link 'Item B'"),
    ]
    assert [(x.depth, y.depth) for x, y in diff.changed] == [(2, 2), (1, 1), (2, 1)]
    assert [e.line for e in diff.added] == ["[8] link 'Item C'"] and diff.removed == []
    assert diff.to_text().split("\n") == [
        "+ link 'Item C'",
        "~ StaticText '2' -> StaticText '3'",
        "~ button 'Checkout' disabled: True -> button 'Checkout' disabled: False",
        "~ link 'Item B' -> link 'Item B' (depth 2 -> 1)",
    ]


def test_an_element_whose_name_and_properties_both_change_is_removed_and_added() -> None:
    after = BASE.replace("[4] button 'Checkout' disabled: True", "[4] button 'Pay now' focused: True")
    diff = diff_observations(BASE, after)
    assert diff.changed == []
    assert [e.line for e in diff.removed] == ["[4] button 'Checkout' disabled: True"]
    assert [e.line for e in diff.added] == ["[4] button 'Pay now' focused: True"]


def test_repeated_elements_align_by_position() -> None:
    """Ten identical rows, one removed from the middle: one removal, nine unchanged."""
    rows = "".join(f"\t\t[{10 + i}] gridcell 'x' required: False\n" for i in range(10))
    before = f"[1] RootWebArea 'Grid'\n\t[2] table ''\n{rows}\t[3] link 'after'"
    after = before.replace("\t\t[15] gridcell 'x' required: False\n", "")
    diff = diff_observations(before, after)
    assert len(diff.removed) == 1 and diff.added == [] and diff.changed == []
    assert len(diff.unchanged) == 12
