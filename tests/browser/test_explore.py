"""The exploration policy as a pure function of a page and a generator (no browser)."""

from __future__ import annotations

import random
from collections import Counter

import pytest

from collection.explore import CLICK_ROLES, TEXT_ROLES, ActionWeights, choose_action, page_words
from common.actions import ActionType
from common.observation import parse_observation

PAGE = parse_observation(
    "Tab 0 (current): Shop\n"
    "\n"
    "[1] RootWebArea 'Shop' focused: True\n"
    "\t[2] link 'Headphones'\n"
    "\t[3] link 'Speakers'\n"
    "\t[4] combobox 'Search' autocomplete: both hasPopup: listbox required: False expanded: False\n"
    "\t[5] button 'Search'\n"
    "\t[6] StaticText 'Wireless noise cancelling'\n"
    "\t[7] heading 'Deals of the week'"
)
STATIC = parse_observation(
    "Tab 0 (current): Text\n\n[1] RootWebArea 'Text'\n\t[2] StaticText 'Nothing to do'"
)


def draws(n: int, seed: int = 0, **kwargs: object) -> list:
    rng = random.Random(seed)
    return [choose_action(PAGE, rng, **kwargs) for _ in range(n)]  # type: ignore[arg-type]


def test_same_seed_same_actions_and_other_seed_other_actions() -> None:
    assert [str(a) for a in draws(50, seed=4)] == [str(a) for a in draws(50, seed=4)]
    assert [str(a) for a in draws(50, seed=4)] != [str(a) for a in draws(50, seed=5)]


def test_kinds_follow_the_weights_over_the_page_elements() -> None:
    kinds = Counter(a.type for a in draws(3000))
    # Default weights click 6, type 2, hover 0.5, scroll 1 (no go_back without history): 9.5 in all.
    assert set(kinds) == {ActionType.CLICK, ActionType.TYPE, ActionType.HOVER, ActionType.SCROLL}
    assert 0.56 < kinds[ActionType.CLICK] / 3000 < 0.70
    assert 0.16 < kinds[ActionType.TYPE] / 3000 < 0.26
    for action in draws(300):
        element = PAGE.get(action.element_id) if action.element_id else None
        if action.type is ActionType.CLICK:
            assert element is not None and element.role in CLICK_ROLES
        if action.type is ActionType.TYPE:
            assert element is not None and element.role in TEXT_ROLES


def test_go_back_only_with_history_and_zero_weights_never_chosen() -> None:
    assert all(a.type is not ActionType.GO_BACK for a in draws(500))
    only_back = ActionWeights(click=0, type=0, hover=0, scroll=0, go_back=1)
    assert {a.type for a in draws(20, weights=only_back, can_go_back=True)} == {ActionType.GO_BACK}
    with pytest.raises(ValueError, match="weight 0"):
        draws(1, weights=only_back, can_go_back=False)
    with pytest.raises(ValueError, match="must be >= 0"):
        ActionWeights(click=-1)


def test_a_page_without_interactive_elements_is_scrolled() -> None:
    rng = random.Random(1)
    assert {choose_action(STATIC, rng).type for _ in range(20)} == {ActionType.SCROLL}


def test_typed_text_comes_from_the_page_or_the_given_words() -> None:
    words = page_words(PAGE)
    assert words == [
        "shop", "headphones", "speakers", "search", "wireless", "noise", "cancelling", "deals", "the", "week",
    ]  # fmt: skip
    only_type = ActionWeights(click=0, type=1, hover=0, scroll=0)
    for action in draws(40, weights=only_type):
        assert action.element_id == "4" and 1 <= len(action.text.split()) <= 3
        assert set(action.text.split()) <= set(words)
    given = draws(40, weights=only_type, words=["alpha", "beta"])
    assert {w for a in given for w in a.text.split()} == {"alpha", "beta"}
    assert {a.press_enter for a in given} == {True, False}
