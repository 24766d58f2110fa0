"""The policy's prompt (objective, earlier steps, current page) and the answer it is trained on."""

from __future__ import annotations

import re
from collections.abc import Sequence

from common.prompts.template import Message
from common.prompts.templates import POLICY, PromptTemplate
from common.schemas import HistoryStep

_THINK_PREFIX = re.compile(r"^\s*let'?s think step[- ]by[- ]step\.?\s*", re.IGNORECASE)
_ANSWER_PHRASE = re.compile(r"in summary,? the next action i will perform is", re.IGNORECASE)


def trajectory_blocks(history: Sequence[HistoryStep], template: PromptTemplate = POLICY) -> str:
    """One ``<step-i>`` block per earlier step, numbered from 1, oldest first."""
    return "\n".join(
        template.part(
            "step", index=i, observation=step.observation, reasoning=step.reasoning, action=step.action
        )
        for i, step in enumerate(history, start=1)
    )


def policy_messages(
    objective: str, observation: str, url: str, history: Sequence[HistoryStep]
) -> list[Message]:
    """The chat the policy answers: the paper's agent prompt, then the instruction template."""
    return POLICY.messages(
        objective=objective,
        trajectory=trajectory_blocks(history),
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
