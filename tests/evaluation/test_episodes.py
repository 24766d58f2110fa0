"""Episodes in real Chromium on the example site: a correct scripted policy passes, a wrong one fails,
the prompt is the policy prompt with its ``<step-i>`` history, and WebArena's early-stop rules fire."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser

from browser_env import BrowserEnv
from common.llm.scripted import ScriptedBackend
from common.prompts import policy_messages
from common.schemas import HistoryStep
from evaluation.agents import (
    Agent,
    AsyncBridge,
    PolicyAgent,
    PolicyServiceAgent,
    evaluation_policy_settings,
)
from evaluation.early_stop import EarlyStopRules
from evaluation.loop import TrialSpec, run_episode
from evaluation.oracles.example_site import ScriptedExampleSiteOracle, ScriptedExampleSiteWrongPolicy
from evaluation.suites.example_site import ExampleSiteSuite
from evaluation.task import Episode, Problem, StopReason
from example_site import load_site
from tests.evaluation import scripts

pytestmark = pytest.mark.browser
TASK_ID = str(load_site().task.config["task_id"])
REVIEWS = "aurora-anc-wireless-over-ear-headphones-reviews.html"


@pytest.fixture(scope="module")
def suite() -> Iterator[ExampleSiteSuite]:
    suite = ExampleSiteSuite()
    yield suite
    suite.close()


@pytest.fixture(scope="module")
def bridge() -> Iterator[AsyncBridge]:
    bridge = AsyncBridge()
    yield bridge
    bridge.close()


@pytest.fixture
def play(browser: Browser, suite: ExampleSiteSuite, bridge: AsyncBridge) -> Iterator:
    env = BrowserEnv(browser, suite.env_config())

    def run(agent: Agent, rules: EarlyStopRules | None = None) -> Episode:
        spec = TrialSpec(Problem(TASK_ID, 0), trial=0, policy_seed=7, temperature=0.5)
        return run_episode(
            env, suite.task(TASK_ID), agent, spec, rules or EarlyStopRules(max_steps=10), bridge.run
        )

    yield run
    env.close()


def test_the_correct_scripted_policy_passes(play) -> None:
    episode = play(ScriptedExampleSiteOracle())
    assert episode.stop_reason is StopReason.STOP
    assert episode.success and episode.verdict.score == 1.0
    assert episode.answer == "Dana Whitfield, Marcus Lee"
    assert [s.action.split(" [")[0] for s in episode.steps] == ["type", "click", "click", "stop"]
    assert all(s.ok for s in episode.steps)
    assert episode.final_url.endswith(REVIEWS)
    assert episode.steps[0].url.endswith("/index.html") and "search.html?q=" in episode.steps[1].url
    assert episode.objective == load_site().task.intent


def test_a_wrong_scripted_policy_fails(play) -> None:
    episode = play(ScriptedExampleSiteWrongPolicy())
    assert episode.stop_reason is StopReason.STOP and episode.final_url.endswith(REVIEWS)
    assert not episode.success and episode.verdict.score == 0.0
    assert "Marcus Lee" in episode.verdict.reason


def test_the_policy_role_sees_the_policy_prompt_with_its_history(play) -> None:
    backend = ScriptedBackend(scripts.example_site_walker)
    episode = play(PolicyAgent(backend, evaluation_policy_settings()))
    assert episode.success
    assert len(backend.calls) == len(episode.steps) == 4
    for i, step in enumerate(episode.steps):
        history = [
            HistoryStep(observation=s.observation, url=s.url, reasoning=s.reasoning, action=s.action)
            for s in episode.steps[:i]
        ]
        expected = policy_messages(
            objective=episode.objective, observation=step.observation, url=step.url, history=history
        )
        assert backend.calls[i] == expected
    assert "<step-3>" in backend.calls[3][-1]["content"] and "<step-4>" not in backend.calls[3][-1]["content"]
    assert episode.steps[0].reasoning.startswith("To search for the product")


def test_three_replies_without_an_action_stop_the_episode(play) -> None:
    episode = play(PolicyAgent(ScriptedBackend(scripts.babble), evaluation_policy_settings()))
    assert episode.stop_reason is StopReason.PARSE_FAILURES
    assert len(episode.steps) == 3 and all(s.action is None and not s.ok for s in episode.steps)
    assert episode.steps[0].raw == "I am not sure what this page is about."  # the reply is kept
    assert "no valid action" in episode.steps[0].error
    assert episode.final_url.endswith("/index.html")  # nothing was executed
    assert not episode.success and "never stopped" in episode.verdict.reason


def test_the_same_action_three_times_stops_the_episode(play) -> None:
    episode = play(PolicyAgent(ScriptedBackend(scripts.scroll_forever), evaluation_policy_settings()))
    assert episode.stop_reason is StopReason.REPEATED_ACTION
    assert [s.action for s in episode.steps] == ["scroll [down]"] * 3
    assert all(s.ok for s in episode.steps) and not episode.success


def test_the_step_budget_ends_an_episode(play) -> None:
    episode = play(ScriptedExampleSiteOracle(), EarlyStopRules(max_steps=2))
    assert episode.stop_reason is StopReason.MAX_STEPS and len(episode.steps) == 2
    assert not episode.success and episode.answer is None


def test_a_policy_service_that_does_not_answer_is_a_policy_error(play) -> None:
    episode = play(PolicyServiceAgent("http://127.0.0.1:9", timeout_s=5))
    assert episode.stop_reason is StopReason.POLICY_ERROR
    assert "policy service failed" in episode.error and not episode.steps
    assert not episode.success
