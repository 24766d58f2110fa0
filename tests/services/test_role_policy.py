"""Policy role on real WebArena pages with scripted replies: prompt, parsing, dedupe, rounds, shortfall."""

from __future__ import annotations

import asyncio

import pytest

from common.prompts import policy_reply
from common.prompts.policy import history_observation
from common.schemas import HistoryStep, PolicyRequest
from common.settings import PolicySettings
from services.policy.role import Policy, reasoning_of
from services.roles import RoleInputError, ignore_parse_failure
from services.seeds import attempt_seed


def settings(**overrides: object) -> PolicySettings:
    values: dict = {"k": 3, "samples_per_round": 4, "max_rounds": 3}
    values.update(overrides)
    return PolicySettings(**values)


def propose(rounds, page, observed: list[str] | None = None, **request: object):
    """Run one proposal; returns the response and the recorded backend calls."""
    config = request.pop("config", settings())
    role = Policy(
        rounds.backend, config, observer=observed.append if observed is not None else ignore_parse_failure
    )
    req = PolicyRequest(objective=page.objective, observation=page.observation, url=page.url, **request)
    return asyncio.run(role.propose(req))


def words(messages: list[dict[str, str]]) -> int:
    return sum(len(m["content"].split()) for m in messages)


def test_prompt_has_objective_trajectory_observation_and_url_in_the_papers_layout(
    scripted, admin_page, fixture_pages
):
    earlier = fixture_pages[40]
    history = [
        HistoryStep(
            observation=earlier.observation,
            url=earlier.url,
            reasoning="Open the catalog first.",
            action=f"click [{earlier.ids[0]}]",
        ),
        HistoryStep(
            observation=earlier.observation, url=earlier.url, reasoning="Then go back.", action="go_back"
        ),
    ]
    rounds = scripted([policy_reply("Look at the orders.", f"click [{admin_page.ids[0]}]")])
    propose(rounds, admin_page, history=history, config=settings(k=1, samples_per_round=1))

    system, user = rounds.calls[0]["messages"]
    assert system["role"] == "system" and user["role"] == "user"
    assert system["content"].startswith(
        "You are an autonomous intelligent agent tasked with navigating a web browser."
    )
    assert "In summary, the next action I will perform is" in system["content"]
    text = user["content"]
    assert text.startswith(f"OBJECTIVE:\n{admin_page.objective}\n\nTRAJECTORY:\n<step-1>\n")
    # earlier pages appear cut down to what each step acted on (common.prompts.history_observation)
    step1 = (
        f"<step-1>\n- OBSERVATION: {history_observation(history[0])}\n"
        f"- REASON FOR ACTION: Open the catalog first.\n- ACTION: click [{earlier.ids[0]}]\n</step-1>"
    )
    step2 = (
        "<step-2>\n- OBSERVATION: "
        + history_observation(history[1])
        + "\n- REASON FOR ACTION: Then go back.\n- ACTION: go_back\n</step-2>"
    )
    current = f"OBSERVATION:\n{admin_page.observation}\nURL: {admin_page.url}\n\nWhat's the next action?"
    assert text.index(step1) < text.index(step2) < text.index(current)
    assert text.endswith(current)


def test_keeps_distinct_valid_actions_and_counts_what_it_drops(scripted, admin_page):
    a, b, field = admin_page.ids[0], admin_page.ids[1], admin_page.ids[2]
    replies = [
        policy_reply("The dashboard links to the reports.", f"click [{a}]"),
        # the same canonical action, written inline instead of fenced
        f"Let's think step-by-step. Reports. In summary, the next action I will perform is `click [{a}]`",
        policy_reply("Search for the product.", f"type [{field}] [Zing Jump Rope]"),
        # a missing press-enter flag means [1]: the same canonical action as the one above
        policy_reply("Search again.", f"type [{field}] [Zing Jump Rope] [1]"),
        policy_reply("Click a ghost.", f"click [{admin_page.missing_id}]"),
        "I am not sure what this page is.",
        policy_reply("Hover the menu.", f"hover [{b}]"),
    ]
    observed: list[str] = []
    rounds = scripted(replies)
    resp = propose(rounds, admin_page, observed, config=settings(samples_per_round=len(replies)))

    assert [c.action for c in resp.candidates] == [
        f"click [{a}]",
        f"type [{field}] [Zing Jump Rope] [1]",
        f"hover [{b}]",
    ]
    assert resp.shortfall is None
    assert resp.candidates[0].reasoning == "The dashboard links to the reports."
    assert resp.candidates[0].raw == replies[0]
    assert resp.candidates[2].reasoning == "Hover the menu."
    assert len(rounds.calls) == 1 and rounds.calls[0]["n"] == len(replies)
    assert sorted(observed) == ["malformed_action", "missing_element"]
    assert resp.usage.calls == 1
    assert resp.usage.prompt_tokens == words(rounds.calls[0]["messages"])
    assert resp.usage.completion_tokens == sum(len(r.split()) for r in replies)
    assert resp.prompt_version.startswith("v")


def test_samples_again_with_derived_seeds_until_k_are_found(scripted, admin_page):
    a, b, c = admin_page.ids[:3]
    rounds = scripted(
        [policy_reply("one", f"click [{a}]"), policy_reply("one again", f"click [{a}]")],
        [policy_reply("two", f"click [{b}]"), "no idea"],
        [policy_reply("three", f"hover [{c}]"), policy_reply("two again", f"click [{b}]")],
    )
    resp = propose(rounds, admin_page, seed=7, config=settings(samples_per_round=2, max_rounds=3))

    assert [cand.action for cand in resp.candidates] == [f"click [{a}]", f"click [{b}]", f"hover [{c}]"]
    assert resp.shortfall is None
    seeds = [call["seed"] for call in rounds.calls]
    assert seeds == [7, attempt_seed(7, 1), attempt_seed(7, 2)]
    assert len(set(seeds)) == 3
    assert resp.usage.calls == 3
    assert resp.usage.prompt_tokens == 3 * words(rounds.calls[0]["messages"])


def test_stops_sampling_as_soon_as_k_distinct_actions_are_found(scripted, admin_page):
    rounds = scripted([policy_reply(f"option {i}", f"click [{admin_page.ids[i]}]") for i in range(4)])
    resp = propose(rounds, admin_page, config=settings(samples_per_round=4, max_rounds=3))
    # only one round was scripted: a second backend call would fail the test
    assert len(rounds.calls) == 1
    assert len(resp.candidates) == 4  # all distinct ones of the round are kept ("at least k")


def test_shortfall_reports_malformed_missing_and_duplicate_counts(scripted, admin_page):
    a = admin_page.ids[0]
    rounds = scripted(
        [
            policy_reply("fine", f"click [{a}]"),
            policy_reply("ghost", f"click [{admin_page.missing_id}]"),
            "no",
        ],
        [policy_reply("same", f"click [{a}]"), "```clack [3]```", policy_reply("gone", "stop [N/A]")],
    )
    resp = propose(rounds, admin_page, config=settings(k=3, samples_per_round=3, max_rounds=2))

    assert [c.action for c in resp.candidates] == [f"click [{a}]", "stop [N/A]"]
    shortfall = resp.shortfall
    assert shortfall is not None
    assert (shortfall.wanted, shortfall.got, shortfall.replies) == (3, 2, 6)
    assert (shortfall.malformed, shortfall.missing_element, shortfall.duplicates) == (2, 1, 1)
    assert "2 malformed" in shortfall.reason and "1 duplicates" in shortfall.reason
    assert resp.usage.calls == 2


def test_no_valid_reply_at_all_gives_an_empty_list_with_its_reason(scripted, admin_page):
    rounds = scripted(["I give up."], ["Still nothing."])
    resp = propose(rounds, admin_page, config=settings(k=2, samples_per_round=2, max_rounds=2))
    assert resp.candidates == []
    assert resp.shortfall is not None
    assert (resp.shortfall.got, resp.shortfall.malformed, resp.shortfall.replies) == (0, 4, 4)


def test_request_overrides_k_and_temperature_and_no_seed_stays_unseeded(scripted, admin_page):
    rounds = scripted(
        [policy_reply(f"r{i}", f"click [{admin_page.ids[i]}]") for i in range(2)],
        [policy_reply(f"r{i}", f"click [{admin_page.ids[i]}]") for i in range(2, 5)],
    )
    resp = propose(rounds, admin_page, k=5, temperature=0.3, config=settings(samples_per_round=2))
    assert len(resp.candidates) == 5
    assert [call["n"] for call in rounds.calls] == [5, 5]  # never fewer samples than k
    assert {call["temperature"] for call in rounds.calls} == {0.3}
    assert [call["seed"] for call in rounds.calls] == [None, None]


@pytest.mark.parametrize("observation", ["just a sentence, not a page", "Tab 0 (current): Dashboard"])
def test_a_request_page_that_is_no_tree_is_the_callers_error(scripted, admin_page, observation):
    rounds = scripted()
    role = Policy(rounds.backend, settings())
    with pytest.raises(RoleInputError, match="observation"):
        asyncio.run(role.propose(PolicyRequest(objective="x", observation=observation)))
    assert rounds.calls == []


@pytest.mark.parametrize(
    ("reply", "reasoning"),
    [
        ("Let's think step-by-step. The grid lists orders. In summary, the next action I will perform is "
         "```click [5]```", "The grid lists orders."),
        ("I will open the menu.\n```hover [5]```", "I will open the menu."),  # no summary phrase
        ("```click [5]```", ""),
    ],
)  # fmt: skip
def test_reasoning_is_what_precedes_the_action_without_the_framing(reply, reasoning):
    assert reasoning_of(reply) == reasoning
