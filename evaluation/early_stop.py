"""WebArena's early-stop rules (``run.py: early_stop``) over an episode's steps.

Checked before every step, in WebArena's order:

1. the step budget: ``len(steps) >= max_steps``;
2. parse failures: the last ``parsing_failures`` steps all gave no valid action;
3. repeated actions: if the last action is not a ``type``, the last ``repeated_actions`` steps
   are all equivalent to it; if it is a ``type``, at least ``repeated_actions`` steps of the
   whole episode are equivalent to it (WebArena counts repeated typing anywhere in the episode).

Equivalence is WebArena's ``is_equivalent`` on id-based actions: click, hover and type compare
the element id only (typing other text into the same box is the same action), scroll the
direction, press the key combination, goto the URL, tab_focus the tab, stop the answer;
new_tab, go_back, go_forward and close_tab are always equivalent to themselves, and two parse
failures are equivalent. Thresholds are WebArena's ``run.py`` defaults (3 and 3, with its
``max_steps`` 30), configurable in ``settings.eval``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from common.actions import Action, ActionParseError, ActionType, parse_action
from evaluation.task import EpisodeStep, StopReason

WEBARENA_MAX_STEPS = 30
WEBARENA_PARSING_FAILURES = 3
WEBARENA_REPEATED_ACTIONS = 3


@dataclass(frozen=True)
class EarlyStopRules:
    max_steps: int = WEBARENA_MAX_STEPS
    parsing_failures: int = WEBARENA_PARSING_FAILURES
    repeated_actions: int = WEBARENA_REPEATED_ACTIONS

    def __post_init__(self) -> None:
        for name in ("max_steps", "parsing_failures", "repeated_actions"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


def _parsed(step: EpisodeStep) -> Action | None:
    if step.action is None:
        return None
    try:
        return parse_action(step.action)
    except ActionParseError:  # the loop stores canonical actions only; be safe with old rows
        return None


def equivalent(a: Action | None, b: Action | None) -> bool:
    """WebArena's ``is_equivalent`` for id-based actions; ``None`` is a parse failure (its NONE)."""
    if a is None or b is None:
        return a is None and b is None
    if a.type is not b.type:
        return False
    match a.type:
        case ActionType.CLICK | ActionType.HOVER | ActionType.TYPE:
            return a.element_id == b.element_id
        case ActionType.SCROLL:
            return a.direction == b.direction
        case ActionType.PRESS | ActionType.GOTO | ActionType.STOP:
            return a.text == b.text
        case ActionType.TAB_FOCUS:
            return a.tab_index == b.tab_index
        case _:  # new_tab, go_back, go_forward, close_tab
            return True


def early_stop(steps: Sequence[EpisodeStep], rules: EarlyStopRules) -> tuple[StopReason, str] | None:
    """Why the episode must stop before its next step, or None to go on."""
    if len(steps) >= rules.max_steps:
        return StopReason.MAX_STEPS, f"reached the step budget of {rules.max_steps} steps"
    k = rules.parsing_failures
    if len(steps) >= k and all(s.action is None for s in steps[-k:]):
        return StopReason.PARSE_FAILURES, f"no valid action in {k} consecutive steps"
    if not steps:
        return None
    actions = [_parsed(s) for s in steps]
    last = actions[-1]
    k = rules.repeated_actions
    if last is not None and last.type is ActionType.TYPE:
        if sum(equivalent(a, last) for a in actions) >= k:
            return StopReason.REPEATED_ACTION, f"typed into [{last.element_id}] {k} times"
    elif len(actions) >= k and all(equivalent(a, last) for a in actions[-k:]):
        return StopReason.REPEATED_ACTION, f"the same action {k} times in a row: {last or 'no valid action'}"
    return None
