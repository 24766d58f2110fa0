"""The MiniWoB++ suite: its fixed tasks and seed splits, and the scripted oracle earning the tasks' own
reward in real Chromium (a policy that never acts earns nothing)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser

from browser_env import BrowserEnv
from browser_env.miniwob import list_tasks
from common.llm.scripted import ScriptedBackend
from evaluation.agents import AsyncBridge, PolicyAgent, evaluation_policy_settings
from evaluation.early_stop import EarlyStopRules
from evaluation.loop import TrialSpec, run_episode
from evaluation.oracles.miniwob import ScriptedMiniWoBOracle
from evaluation.suites.miniwob import EXCLUDED, HELDOUT_SEEDS, TASKS, TRAIN_SEEDS, MiniWoBSuite
from evaluation.task import Problem, StopReason
from tests.evaluation import scripts

# one of each kind of plan: several clicks, a popup to dismiss, a table to read, arithmetic
ORACLE_TASKS = ("click-checkboxes", "login-user-popup", "read-table-2", "simple-algebra")


def test_the_splits_are_fixed_and_disjoint() -> None:
    suite = MiniWoBSuite()
    assert suite.splits() == ("heldout", "train")
    assert (HELDOUT_SEEDS[0], HELDOUT_SEEDS[-1], len(HELDOUT_SEEDS)) == (10_000, 10_049, 50)
    assert (TRAIN_SEEDS[0], TRAIN_SEEDS[-1], len(TRAIN_SEEDS)) == (0, 199, 200)
    heldout, train = suite.problems("heldout"), suite.problems("train")
    assert len(heldout) == len(TASKS) * 50 and len(train) == len(TASKS) * 200
    assert not {p.seed for p in heldout} & {p.seed for p in train}
    assert heldout[:2] == [Problem("click-button", 10_000), Problem("click-button", 10_001)]
    with pytest.raises(ValueError, match="no split 'test'"):
        suite.problems("test")


def test_every_package_task_is_in_the_suite_or_excluded_with_a_reason() -> None:
    excluded = [task for tasks in EXCLUDED.values() for task in tasks]
    assert len(excluded) == len(set(excluded)) and not set(excluded) & set(TASKS)
    assert set(TASKS) | set(excluded) == set(list_tasks())
    assert {
        "click-button",
        "enter-text",
        "click-checkboxes",
        "click-option",
        "login-user",
        "click-tab",
    } <= set(TASKS)
    assert "click-link" in EXCLUDED["hidden by the tree"]


@pytest.fixture(scope="module")
def played(browser: Browser) -> Iterator:
    suite, bridge = MiniWoBSuite(), AsyncBridge()
    env = BrowserEnv(browser, suite.env_config())

    def play(task_id: str, seed: int, agent, max_steps: int = 15):
        spec = TrialSpec(Problem(task_id, seed), 0, policy_seed=1)
        return run_episode(
            env, suite.task(task_id), agent, spec, EarlyStopRules(max_steps=max_steps), bridge.run
        )

    yield play
    env.close()
    suite.close()
    bridge.close()


@pytest.mark.browser
@pytest.mark.parametrize("task_id", ORACLE_TASKS)
def test_the_oracle_earns_the_tasks_own_reward(played, task_id: str) -> None:
    episode = played(task_id, HELDOUT_SEEDS[0], ScriptedMiniWoBOracle())
    assert episode.stop_reason is StopReason.ENDED, (episode.stop_detail, [s.error for s in episode.steps])
    assert episode.success and episode.verdict.details["raw_reward"] == 1.0
    assert episode.verdict.details["done"] is True
    assert all(s.ok for s in episode.steps)


@pytest.mark.browser
def test_the_oracle_dismisses_the_popup_and_retypes() -> None:
    """The login popup swallows the typing that focused a box; the oracle cancels it and types again."""
    from common.observation import parse_observation
    from common.schemas import HistoryStep
    from evaluation.oracles.miniwob import DISMISS, next_action

    page = parse_observation(
        "Tab 0 (current): Login User Popup Task\n\n[2] RootWebArea 'Login User Popup Task' focused: True\n"
        "\t[41] StaticText 'Username'\n\t[3] textbox '' required: False\n\t[42] StaticText 'Password'\n"
        "\t[4] textbox '' required: False\n\t[25] button 'Login'"
    )
    popup = parse_observation(
        page.render() + "\n\t[70] StaticText 'Exit to home page?'\n\t[72] button 'Cancel'"
    )
    utterance = 'Enter the username "vina" and the password "US" into the text fields and press login.'
    first = [HistoryStep(observation=page.render(), action="type [3] [vina] [0]")]
    assert next_action(utterance, popup, first) == ("click [72]", DISMISS)
    dismissed = [*first, HistoryStep(observation=popup.render(), action="click [72]", reasoning=DISMISS)]
    assert next_action(utterance, page, dismissed)[0] == "type [3] [vina] [0]"  # the swallowed step again
    assert next_action(utterance, page, [*dismissed, first[0]])[0] == "type [4] [US] [0]"


@pytest.mark.browser
def test_a_policy_that_never_acts_earns_nothing(played) -> None:
    episode = played(
        "click-button",
        HELDOUT_SEEDS[0],
        PolicyAgent(ScriptedBackend(scripts.babble), evaluation_policy_settings()),
    )
    assert episode.stop_reason is StopReason.PARSE_FAILURES
    assert not episode.success and episode.verdict.details["raw_reward"] == 0.0
    assert "did not end" in episode.verdict.reason


@pytest.mark.browser
def test_leaving_the_task_page_ends_the_episode_as_a_failure(played) -> None:
    """MiniWoB has no way back to a task left by go_back: the episode ends, failed, and the next one
    starts on a fresh page."""
    agent = PolicyAgent(ScriptedBackend(scripts.go_back), evaluation_policy_settings())
    episode = played("click-option", HELDOUT_SEEDS[0], agent)
    assert episode.stop_reason is StopReason.ENDED and len(episode.steps) == 1
    assert not episode.success and "left the task page" in episode.verdict.reason
    assert episode.error is None
    again = played("click-option", HELDOUT_SEEDS[0], ScriptedMiniWoBOracle())
    assert again.success
