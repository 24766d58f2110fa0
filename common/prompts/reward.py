"""The process reward model's prompt and the reading of its "Reason: ... / Score: N" reply.

The parser is lenient about presentation (markdown bold, ``Score: 4/5``, ``4 out of 5``, a
reason on the same line, text after the score) and strict about meaning: no score, a score off
the 1-5 scale or not a whole number, or two different scores in one reply are errors, because a
guessed score would steer the search on noise.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from common.prompts.policy import trajectory_blocks
from common.prompts.template import Message, ReplyParseError
from common.prompts.templates import REWARD
from common.schemas import HistoryStep


class RewardParseError(ReplyParseError):
    """The reward model's reply holds no single valid 1-5 score."""


_MARK = r"[*_]*"
_SCORE = re.compile(
    rf"(?<![A-Za-z]){_MARK}(?:final\s+)?score{_MARK}\s*[:：=]\s*{_MARK}\s*"
    rf"(?P<value>[+-]?\d+(?:\.\d+)?){_MARK}(?:[ \t]*(?:/|out[ \t]+of)[ \t]*(?P<scale>\d+(?:\.\d+)?))?"
    r"(?P<range>[ \t]*(?:-|–|to)[ \t]*\d)?",
    re.IGNORECASE,
)
_REASON = re.compile(rf"(?<![A-Za-z]){_MARK}reason(?:ing)?{_MARK}\s*[:：]{_MARK}\s*", re.IGNORECASE)


def reward_messages(
    objective: str, trajectory: Sequence[HistoryStep], observation: str, url: str
) -> list[Message]:
    """The chat asking for a 1-5 score of ``trajectory`` (ending in the step scored) on its page."""
    return REWARD.messages(
        objective=objective,
        trajectory=trajectory_blocks(trajectory, REWARD),
        observation=observation,
        url_line=REWARD.url_line(url),
    )


def _score_value(match: re.Match[str]) -> int:
    raw, scale = match.group("value"), match.group("scale")
    if match.group("range"):
        raise RewardParseError(f"score {match.group(0).strip()!r} is a range, not one score")
    if scale is not None and float(scale) != 5:
        raise RewardParseError(f"score {raw}/{scale} is not on the 1-5 scale")
    value = float(raw)
    if value != int(value):
        raise RewardParseError(f"score {raw} is not a whole number")
    if not 1 <= value <= 5:
        raise RewardParseError(f"score {raw} is outside 1-5")
    return int(value)


def parse_reward(reply: str) -> tuple[int, str]:
    """``(score, reason)`` from a reply; the reason is ``""`` when the model gave none."""
    matches = list(_SCORE.finditer(reply))
    if not matches:
        raise RewardParseError('no "Score: N" in the reply')
    scores = {_score_value(m) for m in matches}
    if len(scores) > 1:
        raise RewardParseError(f"the reply gives conflicting scores {sorted(scores)}")
    first = matches[0]
    reason_match = _REASON.search(reply, 0, first.start())
    reason = reply[reason_match.end() if reason_match else 0 : first.start()]
    return scores.pop(), reason.strip().strip("*_").strip()
