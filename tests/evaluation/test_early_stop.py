"""WebArena's early-stop rules on step lists (run.py's defaults: 3 parse failures, 3 repeats, 30 steps)."""

from __future__ import annotations

import pytest

from common.actions import parse_action
from evaluation.early_stop import EarlyStopRules, early_stop, equivalent
from evaluation.task import EpisodeStep, StopReason


def steps(*actions: str | None) -> list[EpisodeStep]:
    return [
        EpisodeStep(index=i, url="", observation="", action=a, ok=a is not None)
        for i, a in enumerate(actions)
    ]


RULES = EarlyStopRules()


def test_webarena_defaults() -> None:
    assert (RULES.max_steps, RULES.parsing_failures, RULES.repeated_actions) == (30, 3, 3)


def test_three_consecutive_parse_failures_stop_two_do_not() -> None:
    assert early_stop(steps("click [1]", None, None), RULES) is None
    reason, detail = early_stop(steps("click [1]", None, None, None), RULES)
    assert reason is StopReason.PARSE_FAILURES and "3 consecutive" in detail
    assert early_stop(steps(None, None, "click [2]", None, None), RULES) is None


def test_the_same_action_three_times_in_a_row_stops() -> None:
    assert early_stop(steps("click [5]", "click [5]"), RULES) is None
    assert early_stop(steps("click [5]", "click [5]", "click [6]"), RULES) is None
    assert early_stop(steps("click [5]", "click [6]", "click [5]", "click [5]"), RULES) is None
    reason, _ = early_stop(steps("click [6]", "click [5]", "click [5]", "click [5]"), RULES)
    assert reason is StopReason.REPEATED_ACTION
    reason, _ = early_stop(steps("scroll [down]", "scroll [down]", "scroll [down]"), RULES)
    assert reason is StopReason.REPEATED_ACTION


def test_typing_into_one_box_counts_over_the_whole_episode() -> None:
    """WebArena counts equivalent type actions anywhere, and type compares the element only."""
    typed = steps("type [3] [a] [0]", "click [9]", "type [3] [b] [0]", "click [8]", "type [3] [c] [1]")
    reason, detail = early_stop(typed, RULES)
    assert reason is StopReason.REPEATED_ACTION and "[3]" in detail
    assert early_stop(typed[:4], RULES) is None


def test_the_step_budget_comes_first() -> None:
    rules = EarlyStopRules(max_steps=3)
    reason, detail = early_stop(steps(None, None, None), rules)
    assert reason is StopReason.MAX_STEPS and "3 steps" in detail
    assert early_stop(steps("click [1]", "click [2]"), rules) is None


@pytest.mark.parametrize(
    ("a", "b", "same"),
    [
        ("click [1]", "click [1]", True),
        ("click [1]", "hover [1]", False),
        ("type [1] [x] [0]", "type [1] [y] [1]", True),
        ("scroll [up]", "scroll [down]", False),
        ("press [Control+a]", "press [Control+a]", True),
        ("goto [http://a/]", "goto [http://b/]", False),
        ("tab_focus [1]", "tab_focus [1]", True),
        ("go_back", "go_back", True),
        ("stop [A]", "stop [B]", False),
    ],
)
def test_equivalence_is_webarenas(a: str, b: str, same: bool) -> None:
    assert equivalent(parse_action(a), parse_action(b)) is same
    assert equivalent(None, None) and not equivalent(None, parse_action(a))


def test_thresholds_below_one_are_refused() -> None:
    with pytest.raises(ValueError, match="repeated_actions"):
        EarlyStopRules(repeated_actions=0)
