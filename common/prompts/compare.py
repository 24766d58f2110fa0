"""The redundancy judgement behind pruning: the prompt for two sibling actions and its reply.

The reply is "Reason: ... / Redundant: yes|no" (the reward prompt's two-line shape). The parser
is lenient about presentation (markdown bold, ``true``/``false``, text after the answer) and
strict about meaning: no answer, or two different answers in one reply, is an error, because a
guessed "yes" merges nodes and a guessed "no" silently keeps the redundancy the judge was asked
to find.
"""

from __future__ import annotations

import re

from common.prompts.template import Message, ReplyParseError
from common.prompts.templates import COMPARE


class CompareParseError(ReplyParseError):
    """The judge's reply holds no single yes or no."""


_MARK = r"[*_]*"
_ANSWER = re.compile(
    rf"(?<![A-Za-z]){_MARK}redundant{_MARK}\s*[:：=]\s*{_MARK}\s*(?P<answer>yes|no|true|false)\b",
    re.IGNORECASE,
)
_REASON = re.compile(rf"(?<![A-Za-z]){_MARK}reason(?:ing)?{_MARK}\s*[:：]{_MARK}\s*", re.IGNORECASE)


def compare_messages(
    objective: str,
    page: str,
    url: str,
    action_a: str,
    observation_a: str,
    url_a: str,
    action_b: str,
    observation_b: str,
    url_b: str,
) -> list[Message]:
    """The chat asking whether two actions proposed on ``page`` are redundant."""
    return COMPARE.messages(
        objective=objective or "(not given)",
        page=page or "(not given)",
        url_line=COMPARE.url_line(url),
        action_a=action_a,
        observation_a=observation_a or "(not predicted)",
        url_line_a=COMPARE.url_line(url_a),
        action_b=action_b,
        observation_b=observation_b or "(not predicted)",
        url_line_b=COMPARE.url_line(url_b),
    )


def parse_compare(reply: str) -> tuple[bool, str]:
    """``(redundant, reason)`` from a reply; the reason is ``""`` when the judge gave none."""
    matches = list(_ANSWER.finditer(reply))
    if not matches:
        raise CompareParseError('no "Redundant: yes" or "Redundant: no" in the reply')
    answers = {m.group("answer").lower() in ("yes", "true") for m in matches}
    if len(answers) > 1:
        raise CompareParseError("the reply answers both yes and no")
    first = matches[0]
    reason_match = _REASON.search(reply, 0, first.start())
    reason = reply[reason_match.end() if reason_match else 0 : first.start()]
    return answers.pop(), reason.strip().strip("*_").strip()
