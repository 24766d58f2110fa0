"""The policy's action constraint on real pages: what the whole-reply pattern admits and refuses."""

from __future__ import annotations

import pytest
import regex

from common.actions import SUMMARY_PHRASE
from common.observation import parse_observation
from services.policy.constraint import ACTION_TOKENS, TEXT_FIELD_ROLES, action_constraint


def pattern(page, max_tokens: int = 200) -> regex.Pattern:
    constraint = action_constraint(parse_observation(page.observation), max_tokens)
    assert constraint.regex is not None
    return regex.compile(constraint.regex)


def reply(action: str, reasoning: str = "Let's think step-by-step. The report is one click away. ") -> str:
    return f"{reasoning}{SUMMARY_PHRASE} ```{action}```"


def field_and_other(page) -> tuple[str, str]:
    tree = parse_observation(page.observation)
    field = next(el.id for el in tree.interactive_elements() if el.role in TEXT_FIELD_ROLES)
    other = next(el.id for el in tree.interactive_elements() if el.role not in TEXT_FIELD_ROLES)
    return field, other


def test_admits_the_papers_actions_on_elements_of_the_page(admin_page):
    field, other = field_and_other(admin_page)
    p = pattern(admin_page)
    for action in (f"click [{other}]", f"hover [{field}]", f"type [{field}] [Zing Jump Rope] [1]",
                   "scroll [down]", "go_back", "stop [N/A]", "stop []"):  # fmt: skip
        assert p.fullmatch(reply(action)), action


@pytest.mark.parametrize(
    "action",
    [
        "click [{missing}]",  # not on the page
        "type [{other}] [shirts] [1]",  # typing into something that is no text field
        "type [{field}] [shirts]",  # the flag is spelled out under the constraint
        "goto [http://example.com]",  # left out on purpose
        "press [Enter]",  # not in the paper's action space
        "click [{other}] and more",
    ],
)
def test_refuses_what_would_not_be_a_valid_candidate(admin_page, action):
    field, other = field_and_other(admin_page)
    text = action.format(missing=admin_page.missing_id, other=other, field=field)
    assert not pattern(admin_page).fullmatch(reply(text))


def test_reasoning_is_capped_so_the_action_fits_in_max_tokens(admin_page):
    _, other = field_and_other(admin_page)
    p = pattern(admin_page, max_tokens=ACTION_TOKENS + 10)
    assert p.fullmatch(reply(f"click [{other}]", reasoning="x" * 10))
    assert not p.fullmatch(reply(f"click [{other}]", reasoning="x" * 11))
    assert not p.fullmatch(
        reply(f"click [{other}]", reasoning="a `code` span ")
    )  # no backticks before the fence
