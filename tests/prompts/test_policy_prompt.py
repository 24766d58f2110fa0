"""policy_messages and policy_reply: the policy's chat and the answer it is trained on."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.actions import ActionType, extract_action
from common.observation import parse_observation
from common.prompts import POLICY, policy_messages, policy_reply
from common.prompts.policy import HISTORY_MAX_CHARS, HISTORY_WINDOW, history_observation
from common.schemas import HistoryStep


@pytest.fixture(scope="module")
def transition(fixtures_dir: Path) -> dict:
    return json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())[9]


def steps() -> list[HistoryStep]:
    return [
        HistoryStep(
            observation=f"page {i}", url=f"http://x/{i}", reasoning=f"because {i}", action=f"click [{i}]"
        )
        for i in (11, 22, 33)
    ]


def test_messages_are_system_then_user(transition) -> None:
    messages = policy_messages(transition["objective"], transition["observation"], transition["url"], [])
    assert [m["role"] for m in messages] == ["system", "user"]
    assert all(set(m) == {"role", "content"} for m in messages)
    assert messages[0]["content"] == POLICY.system


def test_user_turn_carries_objective_observation_and_url_in_order(transition) -> None:
    user = policy_messages(transition["objective"], transition["observation"], transition["url"], [])[1][
        "content"
    ]
    assert user.startswith(f"OBJECTIVE:\n{transition['objective']}\n\nTRAJECTORY:\n")
    # the page verbatim, then the URL line, then the question
    assert user.endswith(
        f"OBSERVATION:\n{transition['observation']}\nURL: {transition['url']}\n\nWhat's the next action?"
    )


def test_steps_are_numbered_from_one_in_order_with_their_fields() -> None:
    user = policy_messages("buy it", "current page", "http://x/now", steps())[1]["content"]
    starts = [user.index(f"<step-{i}>\n") for i in (1, 2, 3)]
    assert starts == sorted(starts)
    assert "<step-0>" not in user
    for i, n in enumerate((11, 22, 33), start=1):
        block = user[user.index(f"<step-{i}>") : user.index(f"</step-{i}>")]
        assert block.split("\n")[1:-1] == [
            f"- OBSERVATION: page {n}",
            f"- REASON FOR ACTION: because {n}",
            f"- ACTION: click [{n}]",
        ]
    # the trajectory sits between the objective and the current page
    assert (
        user.index("OBJECTIVE:")
        < user.index("<step-1>")
        < user.index("</step-3>")
        < user.index("OBSERVATION:\ncurrent page")
    )


def test_an_unknown_url_gives_no_url_line() -> None:
    user = policy_messages("buy it", "current page", "", [])[1]["content"]
    assert "URL:" not in user
    assert "TRAJECTORY:\n\n\nOBSERVATION:\ncurrent page\n\nWhat's the next action?" in user


def test_reply_is_the_papers_answer_format_and_parses_back() -> None:
    reply = policy_reply("The search box is [164].", "type [164] [restaurants near CMU] [1]")
    assert reply == (
        "Let's think step-by-step. The search box is [164]. In summary, the next action I will perform is "
        "```type [164] [restaurants near CMU] [1]```"
    )
    action = extract_action(reply)
    assert action.type is ActionType.TYPE
    assert action.text == "restaurants near CMU"


@pytest.mark.parametrize(
    "stored",
    [
        "Let's think step-by-step. The price is shown.",
        "let's think step by step The price is shown.",
        "The price is shown. In summary, the next action I will perform is ```stop [$279.49]```",
    ],
)
def test_reply_does_not_repeat_framing_a_stored_reasoning_already_has(stored: str) -> None:
    reply = policy_reply(stored, "stop [$279.49]")
    assert reply.lower().count("think step") == 1
    assert reply.count("In summary") == 1
    assert "The price is shown." in reply


def test_reply_without_reasoning_stays_well_formed() -> None:
    assert (
        policy_reply("", "go_back")
        == "Let's think step-by-step. In summary, the next action I will perform is ```go_back```"
    )


def test_an_earlier_page_shows_the_neighbourhood_of_the_element_it_acted_on(transition) -> None:
    page = parse_observation(transition["observation"])
    target = page.interactive_elements()[len(page.interactive_elements()) // 2]
    step = HistoryStep(
        observation=transition["observation"], url=transition["url"], action=f"click [{target.id}]"
    )
    shown = history_observation(step)
    lines = shown.split("\n")
    full = transition["observation"].split("\n")
    assert len(shown) < len(transition["observation"]) // 2  # a long admin page, cut down
    assert lines[0] == full[0]  # the tab header stays
    assert all(line in full for line in lines)  # a subset of the page's own lines, in order
    assert [full.index(line) for line in lines] == sorted(full.index(line) for line in lines)
    kept = parse_observation(shown)
    assert kept.get(target.id) is not None
    assert all(kept.get(a.id) is not None for a in target.ancestors())
    at = next(i for i, e in enumerate(page.elements) if e is target)
    window = [e.id for e in page.elements[at - HISTORY_WINDOW : at + HISTORY_WINDOW + 1]]
    assert all(kept.get(i) is not None for i in window)


def test_an_earlier_page_without_an_acted_element_keeps_its_first_whole_lines(transition) -> None:
    for action in ("scroll [down]", "go_back", "click [999999999]"):
        step = HistoryStep(observation=transition["observation"], url=transition["url"], action=action)
        shown = history_observation(step)
        assert 0 < len(shown) <= HISTORY_MAX_CHARS
        assert transition["observation"].startswith(shown + "\n")  # whole lines only


def test_the_step_blocks_carry_the_shortened_pages(transition) -> None:
    step = HistoryStep(observation=transition["observation"], url=transition["url"], action="go_back")
    user = policy_messages(transition["objective"], transition["observation"], transition["url"], [step])[1]
    assert f"- OBSERVATION: {history_observation(step)}\n- REASON FOR ACTION:" in user["content"]
    assert user["content"].count(transition["observation"]) == 1  # only the current page is whole
