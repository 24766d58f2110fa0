"""World-model SFT data from real transitions: (page, URL, action) -> (next URL, next page).

A row's prompt is ``world_model_messages`` exactly as the world-model service builds it (the
canonical action; the objective when the source has one, as the search always sends one), and its
answer is ``world_model_reply``: what the service's parsers read back. Every row is checked by
reading its answer back (``extract_predicted_page``, ``extract_predicted_url``) and comparing with
the real next page and URL; a transition that would not survive the trip is dropped with its
reason, as is one the service would refuse (an action naming an element the page does not show,
``stop``, which WebMCTS never sends to the world model) or one without a known next URL.
Too-long rows are dropped, never cut (``common.prompts.fit``: the target page stays whole).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from common.actions import parse_action, validate
from common.observation import parse_observation
from common.prompts import (
    WORLD_MODEL,
    PageParseError,
    extract_predicted_page,
    extract_predicted_url,
    world_model_messages,
    world_model_reply,
)
from common.prompts.fit import TokenCounter
from training.card import BuildReport, write_card
from training.progress import Progress, ProgressCallback, no_progress
from training.records import DatasetWriter, over_budget
from training.transitions import Transition

KIND = "world_model"


def world_model_row(t: Transition) -> dict[str, Any] | str:
    """The SFT row of one transition, or the reason it cannot be one."""
    action = parse_action(t.action)
    before = parse_observation(t.observation_before)
    if action.is_stop:
        return "stop actions are not predicted (WebMCTS never sends them to the world model)"
    if not before.elements:
        return "the page before has no elements"
    if not validate(action, before):
        return "the action names an element the page does not show (the service refuses it)"
    if not parse_observation(t.observation_after).elements:
        return "the next page has no elements"
    if not t.url_after:
        return "the next URL is unknown"
    reply = world_model_reply(t.observation_after, t.url_after)
    try:
        page = extract_predicted_page(reply)
    except PageParseError:
        page = None
    if page != t.observation_after:
        return "the next page does not read back from the reply (``` inside it, or surrounding whitespace)"
    if extract_predicted_url(reply, base_url=t.url_before or None) != t.url_after:
        return "the next URL does not read back from the reply"
    prompt = world_model_messages(t.observation_before, t.url_before, str(action), t.objective)
    return {
        "messages": [*prompt, {"role": "assistant", "content": reply}],
        "kind": KIND,
        "prompt_version": WORLD_MODEL.version,
        "source": {
            "transition": t.key,
            "origin": t.source,
            "url_before": t.url_before,
            "url_after": t.url_after,
            "action": str(action),
        },
    }


def build_world_model(
    transitions: Iterable[Transition],
    out_dir: str | Path,
    *,
    max_tokens: int | None = None,
    count: TokenCounter | None = None,
    tokenizer: str | None = None,
    on_progress: ProgressCallback = no_progress,
) -> BuildReport:
    """Write ``<out_dir>/world_model.jsonl`` and its card; returns the report."""
    transitions = list(transitions)
    report = BuildReport(
        KIND,
        Path(out_dir),
        counts={KIND: 0},
        max_tokens=max_tokens,
        tokenizer=tokenizer,
        sources=sorted({t.source.split("#")[0] for t in transitions}),
        prompt_versions={KIND: WORLD_MODEL.version},
    )
    seen: set[str] = set()
    with DatasetWriter(out_dir, (KIND,)) as writer:
        for done, t in enumerate(transitions, start=1):
            on_progress(Progress(KIND, done, len(transitions)))
            if t.key in seen:  # the same step seen again (under another objective): one row
                report.duplicates += 1
                continue
            seen.add(t.key)
            row = world_model_row(t)
            if isinstance(row, dict) and over_budget(row["messages"], max_tokens, count):
                row = f"longer than {max_tokens} tokens"
            if isinstance(row, str):
                report.dropped[row] += 1
            elif writer.add(KIND, row) and count is not None:
                report.token_lengths.setdefault(KIND, []).append(count(row["messages"]))
        report.counts.update(writer.counts)
        report.duplicates += writer.duplicates
    write_card(report)
    return report
