"""The rollback reflection prompt, its reply, and the go_back turn of a rollback trajectory."""

from __future__ import annotations

import pytest

from common.actions import ActionType, extract_action
from common.prompts import (
    REFLECTION,
    ReflectionParseError,
    extract_reflection,
    reflection_messages,
    rollback_reply,
)
from common.schemas import HistoryStep, ReflectionRequest

REQUEST = ReflectionRequest(
    objective="Show me the latest order",
    trajectory=[
        HistoryStep(observation="dashboard page", reasoning="Orders are under SALES.", action="click [12]")
    ],
    parent_observation="sales menu page",
    parent_url="http://shop/admin/dashboard",
    failed_action="click [1330]",
    failed_reasoning="Reports may list orders.",
    failed_observation="reports menu page",
    failed_url="http://shop/admin/reports",
    seed=3,
)


def user_text(request: ReflectionRequest = REQUEST) -> str:
    fields = dict(request)  # the request's own field objects, as the reward role passes them
    del fields["seed"], fields["max_tokens"]  # sampling settings, not prompt fields
    messages = reflection_messages(**fields)
    assert messages[0] == {"role": "system", "content": REFLECTION.system}
    return messages[1]["content"]


def test_builder_takes_the_request_fields_by_name() -> None:
    user = user_text()
    assert user.startswith("OBJECTIVE:\nShow me the latest order\n\nTRAJECTORY:\n<step-1>\n")
    assert "- REASON FOR ACTION: Orders are under SALES.\n- ACTION: click [12]\n</step-1>" in user


def test_failed_action_and_its_reason_are_quoted() -> None:
    user = user_text()
    assert (
        "Previously, the action:\n```\nclick [1330]\n```\nwith the reason:\nReports may list orders.\n"
        in user
    )
    assert "has been attempted, and this action will not lead to the task completion." in user


def test_parent_page_then_failed_page_with_their_urls() -> None:
    user = user_text()
    last = "Last Observation:\nsales menu page\nURL: http://shop/admin/dashboard"
    current = "Current Observation:\nreports menu page\nURL: http://shop/admin/reports"
    assert user.index(last) < user.index(current)
    assert user.endswith(f"{current}\n\nWhat's the next action?")


def test_optional_fields_leave_no_empty_labels() -> None:
    bare = REQUEST.model_copy(
        update={"failed_reasoning": "", "parent_url": "", "failed_url": "", "trajectory": []}
    )
    user = user_text(bare)
    assert "with the reason" not in user
    assert "URL:" not in user
    assert "```\nclick [1330]\n```\nhas been attempted" in user


def test_system_asks_for_go_back_in_the_policy_format() -> None:
    assert "go_back: Navigate to the previously viewed page." in REFLECTION.system
    assert 'Start with a "Let\'s think step-by-step." phrase.' in REFLECTION.system
    assert '"In summary, the next action I will perform is ```go_back```"' in REFLECTION.system


REPLY = (
    "Let's think step-by-step. I clicked REPORTS, but the reports menu lists statistics, not orders. "
    "The orders are under SALES, which the previous page showed. In summary, the next action I will "
    "perform is ```go_back```"
)


def test_extract_reflection_keeps_the_reasoning_only() -> None:
    assert extract_reflection(REPLY) == (
        "I clicked REPORTS, but the reports menu lists statistics, not orders. "
        "The orders are under SALES, which the previous page showed."
    )


def test_a_reflection_without_the_action_is_still_a_reflection() -> None:
    assert (
        extract_reflection("REPORTS holds statistics, not orders.") == "REPORTS holds statistics, not orders."
    )


@pytest.mark.parametrize(
    ("reply", "problem"),
    [
        (
            "Let's think step-by-step. Orders are elsewhere. "
            "In summary, the next action I will perform is ```click [466]```",
            "not go_back",
        ),
        ("In summary, the next action I will perform is ```fly [1]```", "unparseable action"),
        ("Let's think step-by-step. In summary, the next action I will perform is ```go_back```", "empty"),
        ("   ", "empty"),
    ],
)
def test_unusable_reflections_raise(reply: str, problem: str) -> None:
    with pytest.raises(ReflectionParseError, match=problem):
        extract_reflection(reply)


def test_rollback_turn_ends_in_go_back_and_parses_as_go_back() -> None:
    turn = rollback_reply(extract_reflection(REPLY))
    assert turn.startswith("Let's think step-by-step. I clicked REPORTS")
    assert turn.endswith("In summary, the next action I will perform is ```go_back```")
    assert extract_action(turn).type is ActionType.GO_BACK


def test_rollback_turn_from_a_raw_reply_does_not_repeat_the_framing() -> None:
    turn = rollback_reply(REPLY)
    assert turn.count("Let's think step-by-step.") == 1
    assert turn.count("In summary") == 1


def test_rollback_turn_needs_a_reflection() -> None:
    with pytest.raises(ReflectionParseError, match="empty"):
        rollback_reply("Let's think step-by-step.")
