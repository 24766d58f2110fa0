"""An output constraint that makes every policy reply a valid action on the current page.

Small models rarely keep the paper's answer format; under this constraint (honoured by the vllm,
transformers and vLLM-behind-openai backends) a reply is free reasoning, the summary phrase, and a
fenced action from the paper's action space whose element id is one of the page's interactive
elements. ``type`` targets only text fields. ``goto`` is left out: a URL a model invents under a
grammar is no better than one it invents freely, and the search reaches pages by acting on them.

The reasoning is capped at ``max_tokens - ACTION_TOKENS`` characters: every token is at least one
character, so the reply always reaches its action before ``max_tokens`` cuts it off.
"""

from __future__ import annotations

import re

from common.actions import SUMMARY_PHRASE
from common.llm import Constraint
from common.observation import Observation

ACTION_TOKENS = 96  # room for the summary phrase and the longest action the pattern allows
TEXT_FIELD_ROLES = frozenset({"textbox", "searchbox", "combobox"})
# typed text or an answer: one bracketed line without control characters
_FREE_TEXT = r"[^\]`\x00-\x1f]{%d,%d}"
# reasoning: anything but a backtick or a control character (newlines allowed)
_REASONING = r"[^`\x00-\x09\x0b-\x1f]"


def action_constraint(page: Observation, max_tokens: int) -> Constraint:
    reasoning_chars = max(0, max_tokens - ACTION_TOKENS)
    ids = [el.id for el in page.interactive_elements()]
    fields = [el.id for el in page.interactive_elements() if el.role in TEXT_FIELD_ROLES]
    actions = [r"scroll \[(?:up|down)\]", "go_back", r"stop \[" + _FREE_TEXT % (0, 40) + r"\]"]
    if ids:
        any_id = "|".join(re.escape(i) for i in dict.fromkeys(ids))
        actions += [rf"click \[(?:{any_id})\]", rf"hover \[(?:{any_id})\]"]
    if fields:
        field_id = "|".join(re.escape(i) for i in dict.fromkeys(fields))
        actions.append(rf"type \[(?:{field_id})\] \[" + _FREE_TEXT % (1, 40) + r"\] \[[01]\]")
    return Constraint(
        regex=rf"{_REASONING}{{0,{reasoning_chars}}}{re.escape(SUMMARY_PHRASE)} ```(?:{'|'.join(actions)})```"
    )
