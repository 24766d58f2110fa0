"""The one place that fits a chat record into a token budget without cutting what it teaches.

A trainer with ``max_length = N`` keeps the first N tokens of each record (TRL's ``keep_start``),
so a record longer than that silently loses its assistant turn, the only part with a loss. Here
records are made to fit before they reach a trainer:

- **Policy records** (``fit_policy_record``, or ``fit_policy_chat`` for a chat that
  ``policy_messages`` built): the prompt is rebuilt with page text cut line by line, earlier pages
  of the history first (oldest first, each down to nothing before the next is touched), then the
  current page from its far end, but never above the line of the element the reply's action names
  (a sample that teaches clicking an element it does not show teaches a wrong action). When that
  is still too long, the lines above that element go, farthest first, all but the page's first
  line (its tab and title) and the element's ancestors: the paper's local compression (section
  3.4: "retain only the elements adjacent to the target UI element, while preserving the original
  hierarchical structure of the A11y tree"). The system prompt (the action space), the objective,
  the reasoning and the assistant turn are never cut.
- **Records that cannot be cut** (``fit_whole``): world-model records, whose target page must stay
  whole and whose input page is what the prediction is made from (a cut input would teach the
  model to invent the cut part), and the TextUI records, whose answers describe the whole page.
  They fit as they are or not at all.

Every function returns the fitted messages (system, user, assistant), or ``None`` when the record
cannot fit: the caller drops it and counts it. Tokens are counted on the whole chat as the trainer
tokenizes it: ``tokenizer.apply_chat_template(messages)`` (``chat_token_counter``), which is what
TRL's ``SFTTrainer`` runs on a prompt + completion record.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from common.actions import ActionParseError, extract_action
from common.observation import parse_observation
from common.prompts.policy import ShownStep, shown_policy_messages, shown_steps
from common.prompts.template import Message
from common.prompts.templates import POLICY
from common.schemas import HistoryStep

TokenCounter = Callable[[list[Message]], int]


class FitError(ValueError):
    """The chat is not one this module knows how to cut (not built by ``policy_messages``)."""


def chat_token_counter(tokenizer: Any) -> TokenCounter:
    """Counts a chat's tokens as ``tokenizer``'s chat template renders and tokenizes it."""

    def count(messages: list[Message]) -> int:
        return len(tokenizer.apply_chat_template(messages, tokenize=True, return_dict=False))

    return count


def load_token_counter(tokenizer_path: str | Path) -> TokenCounter:
    """``chat_token_counter`` over the tokenizer saved in ``tokenizer_path`` (needs transformers)."""
    from transformers import AutoTokenizer

    try:
        tokenizer = AutoTokenizer.from_pretrained(str(tokenizer_path))
    except (OSError, ValueError) as exc:
        raise FitError(f"cannot load a tokenizer from {tokenizer_path}: {exc}") from exc
    if tokenizer.chat_template is None:
        raise FitError(f"the tokenizer in {tokenizer_path} has no chat template to count chats with")
    return chat_token_counter(tokenizer)


def fit_whole(messages: list[Message], *, max_tokens: int, count: TokenCounter) -> list[Message] | None:
    """``messages`` if the whole chat fits in ``max_tokens``, else ``None`` (see the module doc)."""
    return messages if count(messages) <= max_tokens else None


def fit_policy_record(
    objective: str,
    observation: str,
    url: str,
    history: Sequence[HistoryStep],
    reply: str,
    *,
    max_tokens: int,
    count: TokenCounter,
) -> list[Message] | None:
    """The policy record ``policy_messages(objective, observation, url, history)`` + ``reply``,
    cut to fit ``max_tokens`` as the module docstring says, or ``None`` if it cannot fit."""
    return _fit_shown(objective, observation, url, shown_steps(history), reply, max_tokens, count)


def fit_policy_chat(messages: list[Message], *, max_tokens: int, count: TokenCounter) -> list[Message] | None:
    """``fit_policy_record`` for a finished record (system, user, assistant) such as an SFT export
    line: the user turn is read back into its parts (checked by rebuilding it exactly), then cut.

    Raises ``FitError`` for a chat ``policy_messages`` did not build.
    """
    objective, observation, url, steps = parse_policy_chat(messages)
    return _fit_shown(objective, observation, url, steps, messages[2]["content"], max_tokens, count)


def parse_policy_chat(messages: list[Message]) -> tuple[str, str, str, list[ShownStep]]:
    """(objective, current page, URL, shown steps) of a policy chat; ``FitError`` if it is not one."""
    roles = [m.get("role") for m in messages]
    if roles != ["system", "user", "assistant"] or messages[0]["content"] != POLICY.system:
        raise FitError("not a policy record: expected system (the policy prompt), user, assistant")
    match = _USER.fullmatch(messages[1]["content"])
    if match is None:
        raise FitError("the user turn does not follow the policy's instruction template")
    steps = _parse_steps(match["trajectory"])
    parsed = (match["objective"], match["observation"], match["url"] or "", steps)
    if shown_policy_messages(*parsed) != messages[:2]:
        raise FitError("the user turn cannot be rebuilt from its parts (it was not made by policy_messages)")
    return parsed


def _fit_shown(
    objective: str,
    page: str,
    url: str,
    steps: list[ShownStep],
    reply: str,
    max_tokens: int,
    count: TokenCounter,
) -> list[Message] | None:
    def chat(steps: list[ShownStep], page: str) -> list[Message]:
        return [*shown_policy_messages(objective, page, url, steps), {"role": "assistant", "content": reply}]

    def fits(messages: list[Message]) -> bool:
        return count(messages) <= max_tokens

    if fits(whole := chat(steps, page)):
        return whole
    steps = list(steps)
    for i, step in enumerate(steps):  # earlier pages, oldest first
        lines = step.observation.split("\n")

        def with_lines(k: int, i: int = i, lines: list[str] = lines) -> list[Message]:
            trial = [*steps[:i], replace(steps[i], observation="\n".join(lines[:k])), *steps[i + 1 :]]
            return chat(trial, page)

        if not fits(with_lines(0)):
            steps[i] = replace(step, observation="")
            continue
        return with_lines(_most_lines(lambda k: fits(with_lines(k)), 0, len(lines)))
    lines = page.split("\n")

    def with_page_lines(k: int) -> list[Message]:
        return chat(steps, "\n".join(lines[:k]))

    floor = _lines_to_keep(page, reply)
    if fits(with_page_lines(floor)):
        return with_page_lines(_most_lines(lambda k: fits(with_page_lines(k)), floor, len(lines)))
    kept = lines[:floor]
    removable = _above_element(kept) if _element_index(page, reply) == floor - 1 else []

    def without(k: int) -> list[Message]:
        gone = set(removable[:k])
        return chat(steps, "\n".join(line for n, line in enumerate(kept) if n not in gone))

    if not fits(without(len(removable))):
        return None
    fewest = len(removable) - _most_lines(lambda k: fits(without(len(removable) - k)), 0, len(removable))
    return without(fewest)


def _above_element(kept: list[str]) -> list[int]:
    """Indices of the lines above the last one (the acted-on element) that local compression may
    drop, farthest from the element first: all but the first line and the element's ancestors
    (the nearest line above it at each smaller tab depth)."""
    depth = len(kept[-1]) - len(kept[-1].lstrip("\t"))
    ancestors: set[int] = set()
    for n in range(len(kept) - 2, 0, -1):
        line = kept[n]
        level = len(line) - len(line.lstrip("\t"))
        if line.strip() and level < depth:
            ancestors.add(n)
            depth = level
    return [n for n in range(1, len(kept) - 1) if n not in ancestors]


def _most_lines(fits: Callable[[int], bool], low: int, high: int) -> int:
    """The largest k in [low, high] with ``fits(k)``, given ``fits(low)`` and that more lines never
    take fewer tokens (binary search: a few tokenizations per page instead of one per line)."""
    while low < high:
        middle = (low + high + 1) // 2
        if fits(middle):
            low = middle
        else:
            high = middle - 1
    return low


def _lines_to_keep(page: str, reply: str) -> int:
    """How many leading lines of the current page a cut must keep: through the element the reply's
    action names (that element must stay on the page), else the first line."""
    try:
        element_id = extract_action(reply).element_id
    except ActionParseError:
        element_id = None
    element = parse_observation(page).get(element_id) if element_id else None
    if element is None:
        return 1
    found = _element_index(page, reply)
    return len(page.split("\n")) if found is None else found + 1


def _element_index(page: str, reply: str) -> int | None:
    """The line of ``page`` showing the element the reply's action names, if it shows one."""
    try:
        element_id = extract_action(reply).element_id
    except ActionParseError:
        return None
    element = parse_observation(page).get(element_id) if element_id else None
    if element is None:
        return None
    return next((n for n, line in enumerate(page.split("\n")) if line.lstrip("\t") == element.line), None)


def _template_pattern(text: str, groups: dict[str, str]) -> str:
    """A regex matching ``text`` (a template string) with each ``{field}`` replaced by its group;
    a field used twice matches the same text again (a backreference)."""
    sentinels = {name: f"\x00{name}\x00" for name in groups}
    pattern = re.escape(text.format(**sentinels))
    for name, group in groups.items():
        escaped = re.escape(sentinels[name])
        first = pattern.find(escaped)
        if first >= 0:
            rest = pattern[first + len(escaped) :].replace(escaped, f"(?P={name})")
            pattern = pattern[:first] + f"(?P<{name}>{group})" + rest
    return pattern


_URL_LINE = _template_pattern(POLICY.parts["url_line"], {"url": r"[^\n]*"})
_USER = re.compile(
    _template_pattern(
        POLICY.user.replace("{url_line}", "\x01"),
        {"objective": ".*?", "trajectory": ".*?", "observation": ".*?"},
    ).replace(re.escape("\x01"), f"(?:{_URL_LINE})?"),
    re.DOTALL,
)
_STEP = re.compile(
    _template_pattern(
        POLICY.parts["step"],
        {"index": r"\d+", "observation": ".*?", "reasoning": ".*?", "action": r"[^\n]*"},
    ),
    re.DOTALL,
)


def _parse_steps(trajectory: str) -> list[ShownStep]:
    steps: list[ShownStep] = []
    at = 0
    while at < len(trajectory):
        if steps:
            if not trajectory.startswith("\n", at):
                raise FitError("the trajectory's step blocks are not separated by newlines")
            at += 1
        match = _STEP.match(trajectory, at)
        if match is None or int(match["index"]) != len(steps) + 1:
            raise FitError(f"step block {len(steps) + 1} of the trajectory does not follow the template")
        steps.append(ShownStep(match["observation"], match["reasoning"], match["action"]))
        at = match.end()
    return steps
