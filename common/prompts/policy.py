"""The policy's prompt (objective, earlier steps, current page) and the answer it is trained on."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from common.actions import ActionParseError, parse_action
from common.observation import ObservationError, compress_around, truncate
from common.prompts.template import Message
from common.prompts.templates import POLICY, PromptTemplate
from common.schemas import HistoryStep

# Earlier pages in the <step-i> blocks are cut down to what the step acted on, as the released
# code's trace does (state_summary): eight full pages would overflow a 32k context, and the
# current page is still given whole. Changing these changes every policy prompt: bump POLICY's
# revision with them.
HISTORY_WINDOW = 10  # elements kept on each side of the acted-on element (plus their ancestors)
HISTORY_MAX_CHARS = 2000  # a step whose action names no element keeps its page's first lines

_THINK_PREFIX = re.compile(r"^\s*let'?s think step[- ]by[- ]step\.?\s*", re.IGNORECASE)
_ANSWER_PHRASE = re.compile(r"in summary,? the next action i will perform is", re.IGNORECASE)


def history_observation(step: HistoryStep) -> str:
    """The part of an earlier page a ``<step-i>`` block shows: the neighbourhood of the element the
    step acted on (paper 3.1's local compression), or the page's first lines when it named none."""
    try:
        element_id = parse_action(step.action).element_id
    except ActionParseError:
        element_id = None
    if element_id is not None:
        try:
            return compress_around(step.observation, element_id, HISTORY_WINDOW).render()
        except ObservationError:  # the element is not on that page: fall back to its start
            pass
    return truncate(step.observation, max_chars=HISTORY_MAX_CHARS)


@dataclass(frozen=True)
class ShownStep:
    """One ``<step-i>`` block as the prompt shows it: the page as shown, the reasoning, the action.

    ``policy_messages`` shows each earlier page as ``history_observation`` gives it; fitting a
    record into a token budget (``common.prompts.fit``) cuts these shown pages further.
    """

    observation: str
    reasoning: str
    action: str


def shown_steps(history: Sequence[HistoryStep]) -> list[ShownStep]:
    return [ShownStep(history_observation(step), step.reasoning, step.action) for step in history]


def step_blocks(steps: Sequence[ShownStep], template: PromptTemplate = POLICY) -> str:
    """One ``<step-i>`` block per earlier step, numbered from 1, oldest first."""
    return "\n".join(
        template.part(
            "step", index=i, observation=step.observation, reasoning=step.reasoning, action=step.action
        )
        for i, step in enumerate(steps, start=1)
    )


def trajectory_blocks(history: Sequence[HistoryStep], template: PromptTemplate = POLICY) -> str:
    """The ``<step-i>`` blocks of ``history``, each earlier page shown by ``history_observation``."""
    return step_blocks(shown_steps(history), template)


def policy_messages(
    objective: str, observation: str, url: str, history: Sequence[HistoryStep]
) -> list[Message]:
    """The chat the policy answers: the paper's agent prompt, then the instruction template."""
    return shown_policy_messages(objective, observation, url, shown_steps(history))


def shown_policy_messages(
    objective: str, observation: str, url: str, steps: Sequence[ShownStep]
) -> list[Message]:
    """``policy_messages`` with the earlier steps given as shown (see ``ShownStep``)."""
    return POLICY.messages(
        objective=objective,
        trajectory=step_blocks(steps),
        observation=observation,
        url_line=POLICY.url_line(url),
    )


def reasoning_only(text: str) -> str:
    """``text`` without the leading "Let's think step-by-step." and the trailing answer phrase.

    Stored reasonings may or may not carry the paper's framing; stripping it here keeps an
    assistant turn built from them from saying it twice.
    """
    cut = _ANSWER_PHRASE.search(text)
    if cut:
        text = text[: cut.start()]
    return _THINK_PREFIX.sub("", text.strip(), count=1).strip()


def policy_reply(reasoning: str, action: str) -> str:
    """The assistant turn in the paper's answer format, for SFT samples of a trajectory step."""
    thought = reasoning_only(reasoning)
    return POLICY.part("reply", reasoning=f" {thought}" if thought else "", action=action.strip())
