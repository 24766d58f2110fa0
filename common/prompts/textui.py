"""The three UI-understanding tasks of the paper's stage 1 (appendix A tables).

Each builder gives the chat a model answers in the tables' "Let's think step-by-step. ..." style:
the same chat serves as the SFT sample's prompt and as the request to the model that annotates
it (GPT-4o in the paper). The caller compresses the page first where the paper does (element
functionality: only the target's neighbourhood); the builders take the text as given.
"""

from __future__ import annotations

import re

from common.actions import parse_action
from common.observation import diff_observations, parse_observation
from common.prompts.template import Message, PromptTemplate
from common.prompts.templates import DENSE_CAPTION, ELEMENT_FUNCTIONALITY, STATE_TRANSITION

_ELEMENT_REF = re.compile(r"^\s*\[?(\d+)\]?")


def phrasings(template: PromptTemplate) -> int:
    """How many phrasings of its instruction a TextUI template has (instruction enhancement)."""
    return 1 + sum(1 for key in template.parts if re.fullmatch(r"instruction_\d+", key))


def _instruction(template: PromptTemplate, phrasing: int, **fields: object) -> str:
    """Phrasing ``phrasing`` (0 = the paper's) of the template's instruction."""
    if not 0 <= phrasing < phrasings(template):
        raise ValueError(f"{template.name} has phrasings 0..{phrasings(template) - 1}, not {phrasing}")
    return template.part("instruction" if phrasing == 0 else f"instruction_{phrasing + 1}", **fields)


def _textui_messages(
    template: PromptTemplate, observation: str, url: str, instruction: str, reference: str = ""
) -> list[Message]:
    return template.messages(
        observation=observation,
        url_line=template.url_line(url),
        instruction=instruction,
        reference=reference,
        output_line=template.part("output_line", output_style=template.parts["output_style"]),
    )


def caption_messages(observation: str, url: str = "", phrasing: int = 0) -> list[Message]:
    """Dense captioning: describe the whole page, its sections and what they are for."""
    return _textui_messages(DENSE_CAPTION, observation, url, _instruction(DENSE_CAPTION, phrasing))


def element_id_of(element: str) -> str:
    """The id in ``"3230"``, ``"[3230]"`` or a tree line ``"[3230] link 'Topics'"``."""
    match = _ELEMENT_REF.match(element)
    if match is None:
        raise ValueError(f"no element id in {element!r}: expected an id or a line like \"[12] link 'Home'\"")
    return match.group(1)


def element_functionality_messages(
    observation: str, element: str, url: str = "", phrasing: int = 0
) -> list[Message]:
    """Element functionality: what the element (an id, or its tree line) does on this page."""
    element_id = element_id_of(element)
    instruction = _instruction(ELEMENT_FUNCTIONALITY, phrasing, element_id=element_id)
    return _textui_messages(ELEMENT_FUNCTIONALITY, observation, url, instruction)


def _interaction(before: str, action: str) -> str:
    """The action, and for an element action the paper's "where [id] is 'type:..., text:...'"."""
    parsed = parse_action(action)
    canonical = str(parsed)
    element = parse_observation(before).get(parsed.element_id) if parsed.element_id else None
    if element is None:
        return canonical
    return STATE_TRANSITION.part(
        "element", action=canonical, element_id=element.id, role=element.role, name=element.name
    )


def state_transition_messages(
    before: str,
    action: str,
    after: str | None = None,
    url_before: str = "",
    url_after: str = "",
    phrasing: int = 0,
) -> list[Message]:
    """State transition: how the page changes when ``action`` runs on ``before``.

    With ``after`` (the real next page) the chat is the annotator's request: it also shows the
    outcome and its element-level diff (``diff_observations``), so the description is grounded
    instead of guessed. Without it the chat is the paper's training prompt, the one the policy
    learns to answer. ``action`` must parse as a WebArena action (``ActionParseError`` otherwise).
    """
    reference = ""
    if after is not None:
        diff = diff_observations(before, after).to_text()
        reference = STATE_TRANSITION.part(
            "reference",
            observation=after,
            url_line=STATE_TRANSITION.url_line(url_after),
            changes=STATE_TRANSITION.part("changes", diff=diff) if diff else "",
        )
    instruction = _instruction(STATE_TRANSITION, phrasing, interaction=_interaction(before, action))
    return _textui_messages(STATE_TRANSITION, before, url_before, instruction, reference=reference)
