"""Reward role on real WebArena pages with scripted replies: rubric prompt, score parsing, retries,
the rollback reflection."""

from __future__ import annotations

import asyncio

import pytest

from common.prompts import policy_reply
from common.schemas import HistoryStep, ReflectionRequest, RewardRequest
from common.settings import RewardSettings
from services.reward.role import Reward
from services.roles import RoleError, RoleInputError
from services.seeds import attempt_seed


def make_role(rounds, retries: int = 2, observed: list[str] | None = None) -> Reward:
    return Reward(
        rounds.backend,
        RewardSettings(retries=retries),
        observer=observed.append if observed is not None else (lambda kind: None),
    )


def reward_request(admin_page, forum_page, **extra: object) -> RewardRequest:
    steps = [
        HistoryStep(
            observation=admin_page.observation,
            url=admin_page.url,
            reasoning="The reports menu has the bestsellers.",
            action=f"click [{admin_page.ids[0]}]",
        ),
        HistoryStep(
            observation=forum_page.observation,
            url=forum_page.url,
            reasoning="Open the first post.",
            action=f"click [{forum_page.ids[0]}]",
        ),
    ]
    return RewardRequest(
        objective=admin_page.objective,
        trajectory=steps,
        observation=forum_page.observation,
        url=forum_page.url,
        **extra,
    )


def test_prompt_has_the_rubric_objective_steps_page_and_url(scripted, admin_page, forum_page):
    rounds = scripted(["Reason: on track.\nScore: 3"])
    asyncio.run(make_role(rounds).score(reward_request(admin_page, forum_page)))
    system, user = rounds.calls[0]["messages"]
    assert "Rate the trajectory on a scale of 1 to 5" in system["content"]
    assert "Reason: <your thoughts and reasoning process for the score>" in system["content"]
    text = user["content"]
    assert admin_page.objective in text.split("\n", 1)[0]
    step1 = (
        f"<step-1>\n- REASON FOR ACTION: The reports menu has the bestsellers.\n"
        f"- ACTION: click [{admin_page.ids[0]}]\n</step-1>"
    )
    step2 = (
        f"<step-2>\n- REASON FOR ACTION: Open the first post.\n"
        f"- ACTION: click [{forum_page.ids[0]}]\n</step-2>"
    )
    page = f"{forum_page.observation}\nURL: {forum_page.url}"
    assert text.index(step1) < text.index(step2) < text.index(page)


@pytest.mark.parametrize(("score", "value"), [(1, 0.0), (2, 0.25), (3, 0.5), (4, 0.75), (5, 1.0)])
def test_score_and_reason_are_read_and_the_value_is_normalised(
    scripted, admin_page, forum_page, score, value
):
    rounds = scripted([f"Reason: The agent found the bestseller report.\nScore: {score}"])
    resp = asyncio.run(make_role(rounds).score(reward_request(admin_page, forum_page)))
    assert (resp.score, resp.value) == (score, value)
    assert resp.reason == "The agent found the bestseller report."
    assert resp.usage.calls == 1 and resp.usage.prompt_tokens > 0


def test_a_reply_without_a_valid_score_is_retried_with_a_new_seed(scripted, admin_page, forum_page):
    observed: list[str] = []
    rounds = scripted(
        ["The agent did fine."], ["Reason: great.\nScore: 9"], ["Reason: good progress.\nScore: 4"]
    )
    resp = asyncio.run(
        make_role(rounds, observed=observed).score(reward_request(admin_page, forum_page, seed=3))
    )
    assert resp.score == 4
    assert [call["seed"] for call in rounds.calls] == [3, attempt_seed(3, 1), attempt_seed(3, 2)]
    assert observed == ["malformed_score", "malformed_score"]
    assert resp.usage.calls == 3


def test_a_judge_that_never_scores_is_an_error_never_a_zero(scripted, admin_page, forum_page):
    rounds = scripted(["I cannot judge this."], ["Score: 0"])
    with pytest.raises(RoleError, match="2 attempts") as caught:
        asyncio.run(make_role(rounds, retries=1).score(reward_request(admin_page, forum_page)))
    assert "outside 1-5" in str(caught.value)  # the last attempt's problem
    assert caught.value.usage.calls == 2


def test_a_result_page_that_is_no_tree_is_the_callers_error(scripted, admin_page):
    rounds = scripted()
    req = RewardRequest(objective=admin_page.objective, observation="Error 502 Bad Gateway")
    with pytest.raises(RoleInputError, match="observation"):
        asyncio.run(make_role(rounds).score(req))
    assert rounds.calls == []


def reflection_request(admin_page, forum_page) -> ReflectionRequest:
    return ReflectionRequest(
        objective=admin_page.objective,
        parent_observation=admin_page.observation,
        parent_url=admin_page.url,
        failed_action=f"click [{admin_page.ids[1]}]",
        failed_reasoning="The forum may list bestsellers.",
        failed_observation=forum_page.observation,
        failed_url=forum_page.url,
        seed=5,
    )


def test_reflection_prompt_and_reply(scripted, admin_page, forum_page):
    reply = policy_reply("The forum has no sales data; the dashboard's reports do.", "go_back")
    rounds = scripted([reply])
    resp = asyncio.run(make_role(rounds).reflect(reflection_request(admin_page, forum_page)))
    assert resp.reflection == "The forum has no sales data; the dashboard's reports do."
    assert resp.usage.calls == 1 and resp.prompt_version.startswith("v")
    text = rounds.calls[0]["messages"][1]["content"]
    assert f"```\nclick [{admin_page.ids[1]}]\n```" in text
    assert "The forum may list bestsellers." in text
    last = f"Last Observation:\n{admin_page.observation}\nURL: {admin_page.url}"
    current = f"Current Observation:\n{forum_page.observation}\nURL: {forum_page.url}"
    assert text.index(last) < text.index(current)


def test_a_reflection_that_does_not_go_back_is_retried_then_an_error(scripted, admin_page, forum_page):
    observed: list[str] = []
    rounds = scripted(
        [policy_reply("Try another link.", f"click [{admin_page.ids[0]}]")],
        ["   "],
        [policy_reply("Wrong again.", "stop [N/A]")],
    )
    with pytest.raises(RoleError, match="3 attempts") as caught:
        asyncio.run(make_role(rounds, observed=observed).reflect(reflection_request(admin_page, forum_page)))
    assert "not go_back" in str(caught.value)
    assert observed == ["malformed_reflection"] * 3
    assert [call["seed"] for call in rounds.calls] == [5, attempt_seed(5, 1), attempt_seed(5, 2)]
