"""The rollback reflection (paper section 3.3) and the ``go_back`` turn built from it.

For a failed sibling S of a valuable step C under their parent P, the judge model is shown the
trajectory up to P, the action that led to S, and both pages, and writes, as the agent standing
on S, why that action cannot help and that going back is the fix. The rollback trajectory's
assistant turn at S is that reflection followed by ``go_back`` in the policy's answer format.
"""

from __future__ import annotations

from collections.abc import Sequence

from common.actions import ActionParseError, ActionType, NoActionFoundError, extract_action
from common.prompts.policy import policy_reply, reasoning_only, trajectory_blocks
from common.prompts.template import Message, ReplyParseError
from common.prompts.templates import REFLECTION
from common.schemas import HistoryStep


class ReflectionParseError(ReplyParseError):
    """The reflection is empty or ends in an action other than ``go_back``."""


def reflection_messages(
    objective: str,
    trajectory: Sequence[HistoryStep],
    parent_observation: str,
    failed_action: str,
    failed_observation: str,
    failed_reasoning: str = "",
    parent_url: str = "",
    failed_url: str = "",
) -> list[Message]:
    """The chat asking why ``failed_action`` (from P to S) was wrong; names match ReflectionRequest."""
    reasoning_block = (
        REFLECTION.part("failed_reasoning_block", reasoning=failed_reasoning.strip())
        if failed_reasoning.strip()
        else ""
    )
    return REFLECTION.messages(
        objective=objective,
        trajectory=trajectory_blocks(trajectory, REFLECTION),
        failed_action=failed_action,
        failed_reasoning_block=reasoning_block,
        parent_observation=parent_observation,
        parent_url_line=REFLECTION.url_line(parent_url),
        failed_observation=failed_observation,
        failed_url_line=REFLECTION.url_line(failed_url),
    )


def extract_reflection(reply: str) -> str:
    """The reflection's reasoning, without the "Let's think" opener and the closing action.

    A reply that ends in some other action than ``go_back`` contradicts the rollback it is for,
    so it is an error (the caller retries) rather than a reflection.
    """
    try:
        action = extract_action(reply)
    except NoActionFoundError:
        action = None
    except ActionParseError as exc:
        raise ReflectionParseError(f"the reflection ends in an unparseable action: {exc}") from exc
    if action is not None and action.type is not ActionType.GO_BACK:
        raise ReflectionParseError(f"the reflection ends in {action}, not go_back")
    reasoning = reasoning_only(reply)
    if not reasoning:
        raise ReflectionParseError("the reflection is empty")
    return reasoning


def rollback_reply(reflection: str) -> str:
    """The assistant turn at S: the reflection, then "... I will perform is ```go_back```"."""
    reasoning = reasoning_only(reflection)
    if not reasoning:
        raise ReflectionParseError("the reflection is empty")
    return policy_reply(reasoning, str(ActionType.GO_BACK.value))
