"""reward_messages and parse_reward on the replies judges really give."""

from __future__ import annotations

import pytest

from common.prompts import REWARD, ReplyParseError, RewardParseError, parse_reward, reward_messages
from common.schemas import HistoryStep

TRAJECTORY = [
    HistoryStep(observation="dashboard", reasoning="Orders live under SALES.", action="click [12]"),
    HistoryStep(observation="menu open", reasoning="The Orders link is [466].", action="click [466]"),
]


def test_messages_carry_objective_steps_page_and_url() -> None:
    messages = reward_messages(
        "Show me the latest order", TRAJECTORY, "the order grid", "http://shop/admin/order"
    )
    assert messages[0] == {"role": "system", "content": REWARD.system}
    user = messages[1]["content"]
    assert user.startswith("** High-level Instruction **:Show me the latest order\n** Action History **:\n")
    one, two = user.index("<step-1>"), user.index("<step-2>")
    assert one < two < user.index("The current web page's accessibility tree of the last state:")
    assert "- REASON FOR ACTION: Orders live under SALES.\n- ACTION: click [12]\n</step-1>" in user
    assert "- REASON FOR ACTION: The Orders link is [466].\n- ACTION: click [466]\n</step-2>" in user
    # the judge scores the resulting page, not the pages the steps started from
    assert "dashboard" not in user
    assert user.endswith("last state:\nthe order grid\nURL: http://shop/admin/order\n\n** Your Response **:")


def test_no_url_no_url_line() -> None:
    assert "URL:" not in reward_messages("x", TRAJECTORY, "page", "")[1]["content"]


@pytest.mark.parametrize(
    ("reply", "score", "reason"),
    [
        ("Reason: The agent opened the order grid.\nScore: 4", 4, "The agent opened the order grid."),
        ("**Reason:** Opened the grid.\n**Score:** 3", 3, "Opened the grid."),
        ("Reason: Good.\nScore: **5**", 5, "Good."),
        ("Reason: Partly done.\nScore: 4/5", 4, "Partly done."),
        ("Reason: Partly done.\nScore: 2 out of 5", 2, "Partly done."),
        ("Reason: Loops on the menu. Score: 1", 1, "Loops on the menu."),
        ("Reason: ok\nScore: 3\n\nLet me know if you need anything else.", 3, "ok"),
        (
            "Reason: The trajectory clicks SALES and then Orders.\nThe grid is shown.\n\nScore: 4",
            4,
            "The trajectory clicks SALES and then Orders.\nThe grid is shown.",
        ),
        ("The agent got there.\nFinal score: 5", 5, "The agent got there."),
        ("Reason: ok\nScore: 4\nScore: 4", 4, "ok"),  # repeated, not conflicting
        ("Reason: ok\nScore: 4.0", 4, "ok"),
        ("Score: 2", 2, ""),
        # a rubric quoted in the reason is not a score
        (
            "Reason: not '5: The task is perfectly completed' but close.\nScore: 4",
            4,
            "not '5: The task is perfectly completed' but close.",
        ),
    ],
)
def test_realistic_replies(reply: str, score: int, reason: str) -> None:
    assert parse_reward(reply) == (score, reason)


@pytest.mark.parametrize(
    ("reply", "problem"),
    [
        ("Reason: The agent did well.", 'no "Score: N"'),
        ("", 'no "Score: N"'),
        ("Reason: I would give it a four.\nScore: four", 'no "Score: N"'),
        ("Reason: x\nScore: 0", "outside 1-5"),
        ("Reason: x\nScore: 6", "outside 1-5"),
        ("Reason: x\nScore: -1", "outside 1-5"),
        ("Reason: x\nScore: 4.5", "not a whole number"),
        ("Reason: x\nScore: 7/10", "not on the 1-5 scale"),
        ("Reason: x\nScore: 3-4", "range"),
        ("Reason: first I thought Score: 2, but\nScore: 4", r"conflicting scores \[2, 4\]"),
    ],
)
def test_malformed_replies_raise_with_the_problem(reply: str, problem: str) -> None:
    with pytest.raises(RewardParseError, match=problem) as caught:
        parse_reward(reply)
    assert isinstance(caught.value, ReplyParseError)
    assert isinstance(caught.value, ValueError)
