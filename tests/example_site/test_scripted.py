"""The demo's scripted models, run through the real roles: the replies parse as a model's would."""

from __future__ import annotations

import asyncio

import pytest

from common.llm.base import LLMError
from common.llm.scripted import ScriptedBackend
from common.prompts import reward_messages
from common.schemas import (
    HistoryStep,
    PolicyRequest,
    ReflectionRequest,
    RewardRequest,
    WorldModelRequest,
)
from common.settings import PolicySettings, RewardSettings, WorldModelSettings
from example_site import load_site, scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.world_model.role import WorldModel

SITE = load_site()
TASK = SITE.task


def run(coro):
    return asyncio.run(coro)


@pytest.fixture(scope="module")
def roles() -> tuple[Policy, WorldModel, Reward]:
    return (
        Policy(ScriptedBackend(scripted.policy), PolicySettings()),
        WorldModel(ScriptedBackend(scripted.world_model), WorldModelSettings()),
        Reward(ScriptedBackend(scripted.reward), RewardSettings()),
    )


def step(url: str, action: str) -> HistoryStep:
    return HistoryStep(observation=SITE.page(url).text, url=url, reasoning="", action=action)


@pytest.mark.parametrize("page", list(SITE.pages.values()), ids=lambda p: p.name)
def test_the_policy_proposes_the_pages_actions(roles, page) -> None:
    policy = roles[0]
    response = run(
        policy.propose(PolicyRequest(objective=TASK.intent, observation=page.text, url=page.url, seed=7))
    )
    proposed = {c.action for c in response.candidates}
    sensible = {t.action for t in SITE.transitions_from(page.url)}
    if page.url == TASK.goal_url:
        sensible.add(f"stop [{TASK.answer}]")
    assert proposed <= sensible
    assert len(proposed) >= min(3, len(sensible))
    reasons = {t.action: t.reason for t in SITE.transitions_from(page.url)} | {
        f"stop [{TASK.answer}]": TASK.answer_reason
    }
    for candidate in response.candidates:
        assert reasons[candidate.action] in candidate.reasoning


def test_the_policys_order_follows_the_seed() -> None:
    url = "http://market.websynth.test/electronics.html"  # four actions: the seed decides which three
    messages = _policy_messages(url)
    first = scripted.policy(messages, n=4, seed=1, temperature=1.0)
    assert scripted.policy(messages, n=4, seed=1, temperature=1.0) == first
    orders = {tuple(scripted.policy(messages, n=4, seed=s, temperature=1.0)) for s in range(10)}
    assert len(orders) > 1
    assert all(
        reply.endswith("```") and "In summary, the next action I will perform is ```" in reply
        for reply in first
    )


def _policy_messages(url: str):
    from common.prompts import policy_messages

    return policy_messages(TASK.intent, SITE.page(url).text, url, [])


@pytest.mark.parametrize(
    "transition", SITE.transitions, ids=lambda t: f"{t.url.rsplit('/', 1)[1]}:{t.action}"
)
def test_the_world_model_follows_the_graph(roles, transition) -> None:
    world = roles[1]
    page = SITE.page(transition.url)
    response = run(
        world.predict(WorldModelRequest(observation=page.text, url=page.url, action=transition.action))
    )
    assert response.url == transition.next_url
    assert response.url_source == "model"
    assert response.observation == SITE.page(transition.next_url).text


def test_an_action_the_site_does_not_know_leaves_the_page_as_it_was(roles) -> None:
    world = roles[1]
    home = SITE.page(TASK.start_url)
    response = run(
        world.predict(WorldModelRequest(observation=home.text, url=home.url, action="click [1503]"))
    )
    assert (response.observation, response.url) == (home.text, home.url)
    typed = run(
        world.predict(
            WorldModelRequest(observation=home.text, url=home.url, action="type [152] [earbuds] [1]")
        )
    )
    assert typed.url == SITE.transition(home.url, "type [152] [Aurora ANC headphones] [1]").next_url


def test_the_reward_grows_along_the_shortest_path_and_is_highest_for_the_answer(roles) -> None:
    reward = roles[2]
    history: list[HistoryStep] = []
    scores = []
    for t in SITE.shortest_path(TASK.start_url, TASK.goal_url):
        history.append(step(t.url, t.action))
        scored = run(
            reward.score(
                RewardRequest(
                    objective=TASK.intent,
                    trajectory=history,
                    observation=SITE.page(t.next_url).text,
                    url=t.next_url,
                )
            )
        )
        scores.append(scored.score)
    history.append(step(TASK.goal_url, f"stop [{TASK.answer}]"))
    final = run(
        reward.score(
            RewardRequest(
                objective=TASK.intent,
                trajectory=history,
                observation=SITE.page(TASK.goal_url).text,
                url=TASK.goal_url,
            )
        )
    )
    assert scores == sorted(scores) and scores[0] >= 3
    assert final.score == 5 and final.value == 1.0
    assert scores[-1] < 5


@pytest.mark.parametrize(
    ("url", "action", "result_url", "best"),
    [
        (
            "http://market.websynth.test/",
            "click [1510]",
            "http://market.websynth.test/breeze-sport-wireless-earbuds.html",
            2,
        ),  # sideways
        (
            "http://market.websynth.test/aurora-anc-wireless-over-ear-headphones-reviews.html",
            "click [7001]",
            "http://market.websynth.test/",
            1,
        ),  # away from the answer
        (
            "http://market.websynth.test/",
            "click [1503]",
            "http://market.websynth.test/",
            1,
        ),  # nothing happened
        (
            "http://market.websynth.test/aurora-anc-wireless-over-ear-headphones-reviews.html",
            "stop [Tom Rivera]",
            "http://market.websynth.test/aurora-anc-wireless-over-ear-headphones-reviews.html",
            1,
        ),
        (
            "http://market.websynth.test/aurora-anc-wireless-over-ear-headphones-reviews.html",
            "stop [Dana Whitfield]",
            "http://market.websynth.test/aurora-anc-wireless-over-ear-headphones-reviews.html",
            3,
        ),
    ],
)
def test_steps_that_do_not_progress_score_low(roles, url, action, result_url, best) -> None:
    scored = run(
        roles[2].score(
            RewardRequest(
                objective=TASK.intent,
                trajectory=[step(url, action)],
                observation=SITE.page(result_url).text,
                url=result_url,
            )
        )
    )
    assert scored.score == best
    assert scored.reason


def test_a_reflection_ends_in_go_back_and_names_both_pages(roles) -> None:
    reward = roles[2]
    parent, failed = (
        SITE.page(TASK.start_url),
        SITE.page("http://market.websynth.test/breeze-sport-wireless-earbuds.html"),
    )
    response = run(
        reward.reflect(
            ReflectionRequest(
                objective=TASK.intent,
                trajectory=[],
                parent_observation=parent.text,
                parent_url=parent.url,
                failed_action="click [1510]",
                failed_observation=failed.text,
                failed_url=failed.url,
            )
        )
    )
    assert "click [1510]" in response.reflection
    assert "Breeze Sport" in response.reflection and "Harbor Lane Market" in response.reflection


def test_a_script_sent_the_wrong_prompt_is_a_backend_error() -> None:
    backend = ScriptedBackend(scripted.policy)
    messages = reward_messages(TASK.intent, [], SITE.page(TASK.start_url).text, TASK.start_url)
    with pytest.raises(LLMError, match="not the policy prompt"):
        run(backend.generate(messages, n=1))


OTHER = "What is the top-1 best-selling product in 2022"


def test_another_task_is_refused_by_every_scripted_role_with_the_reason(roles) -> None:
    """The scripts know one task: another objective gets a clear refusal, not a plausible-looking tree."""
    policy, world_model, reward = roles
    start = SITE.page(TASK.start_url)
    with pytest.raises(LLMError, match="scripted policy answers only the example task") as refused:
        run(policy.propose(PolicyRequest(objective=OTHER, observation=start.text, url=start.url, seed=1)))
    assert "WEBSYNTH_POLICY__LLM__BACKEND=openai" in str(refused.value)
    scoring = RewardRequest(objective=OTHER, trajectory=[], observation=start.text, url=start.url)
    with pytest.raises(LLMError, match="scripted reward answers only the example task"):
        run(reward.score(scoring))
    with pytest.raises(LLMError, match="scripted world model answers only the example task"):
        run(world_model.predict(WorldModelRequest(
            objective=OTHER, observation=start.text, url=start.url, action="click [2631]"
        )))  # fmt: skip


def test_a_page_of_another_site_is_refused_by_the_scripted_world_model(roles) -> None:
    _, world_model, _ = roles
    page = "Tab 0 (current): Dashboard\n\n[1] RootWebArea 'Dashboard' focused: True\n\t[2] link 'Sales'"
    request = WorldModelRequest(observation=page, url="http://localhost:7780/admin", action="click [2]")
    with pytest.raises(LLMError, match=r"knows only http://market\.websynth\.test"):
        run(world_model.predict(request))
