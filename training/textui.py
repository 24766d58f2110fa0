"""Stage-1 UI-understanding data (paper 3.1): dense captions, element functionality, state
transitions, from real transitions and a teacher's answers.

- **dense_caption**: one row per distinct page (the pages before and after each transition; the
  same page numbered differently by Chromium counts once), ``caption_messages``.
- **element_functionality**: the page locally compressed around the element each transition acted
  on (``compress_around``, ``window`` elements each side), ``element_functionality_messages``.
- **state_transition**: one row per distinct transition; the row's prompt is the paper's training
  prompt (``state_transition_messages`` without the next page), while the teacher is asked the
  annotator's form, which also shows the real next page and the diff, so its answer is grounded.

Each item gets one of its kind's instruction phrasings (instruction enhancement), chosen from a
hash of its content and the seed, and recorded as ``phrasing``. Rows are the builder's chat plus
the teacher's answer; answers that fail ``training.teacher.answer_problem`` are dropped and
counted by reason (with the answer, in ``dropped.jsonl``). Too-long rows are dropped the same way
when a token budget is given (``common.prompts.fit.fit_whole``: a caption describes the whole page).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.actions import parse_action
from common.observation import ObservationError, compress_around, parse_observation
from common.prompts import (
    DENSE_CAPTION,
    ELEMENT_FUNCTIONALITY,
    STATE_TRANSITION,
    caption_messages,
    element_functionality_messages,
    phrasings,
    state_transition_messages,
)
from common.prompts.fit import TokenCounter
from training.card import BuildReport, write_card
from training.progress import Progress, ProgressCallback, no_progress
from training.records import DatasetWriter, over_budget
from training.teacher import Answer, Teacher
from training.transitions import Transition, canonical_key

KINDS = ("dense_caption", "element_functionality", "state_transition")  # the paper's order
TEMPLATES = {
    "dense_caption": DENSE_CAPTION,
    "element_functionality": ELEMENT_FUNCTIONALITY,
    "state_transition": STATE_TRANSITION,
}


@dataclass(frozen=True)
class Item:
    """One question for the teacher: the row's prompt, the teacher's request, what it came from."""

    kind: str
    key: str
    messages: list[dict[str, str]]  # the row's system + user turns
    request: list[dict[str, str]]  # what the teacher is asked (the same, or the annotator form)
    screenshots: tuple[bytes | None, ...]
    phrasing: int
    source: dict[str, Any]


def pick_phrasing(kind: str, key: str, seed: int, enhance: bool) -> int:
    if not enhance:
        return 0
    digest = hashlib.sha256(f"{seed}:{kind}:{key}".encode()).digest()
    return int.from_bytes(digest[:4], "big") % phrasings(TEMPLATES[kind])


def textui_items(
    transitions: Iterable[Transition],
    kinds: Sequence[str] = KINDS,
    *,
    window: int = 10,
    seed: int = 0,
    enhance: bool = True,
) -> list[Item]:
    """The distinct questions of each kind, in the paper's order of kinds."""
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        raise ValueError(f"unknown TextUI kinds {unknown}; choose from {list(KINDS)}")
    transitions = list(transitions)
    makers = {
        "dense_caption": _captions,
        "element_functionality": _functionalities,
        "state_transition": _state_transitions,
    }
    items: list[Item] = []
    for kind in (k for k in KINDS if k in kinds):
        seen: set[str] = set()
        for item in makers[kind](transitions, window, seed, enhance):
            if item.key not in seen:
                seen.add(item.key)
                items.append(item)
    return items


def _captions(transitions: list[Transition], window: int, seed: int, enhance: bool) -> Iterable[Item]:
    """One caption per distinct page; of its sightings, the first with a known URL is shown."""
    pages: dict[str, tuple[Transition, str, str, bytes | None, str]] = {}
    for t in transitions:
        for page, url, shot, side in (
            (t.observation_before, t.url_before, t.screenshot_before, "before"),
            (t.observation_after, t.url_after, t.screenshot_after, "after"),
        ):
            if not parse_observation(page).elements:
                continue
            key = canonical_key(page)
            if key not in pages or (url and not pages[key][2]):
                pages[key] = (t, page, url, shot, side)
    for key, (t, page, url, shot, side) in pages.items():
        phrasing = pick_phrasing("dense_caption", key, seed, enhance)
        messages = caption_messages(page, url, phrasing)
        yield Item(
            "dense_caption",
            key,
            messages,
            messages,
            (shot,),
            phrasing,
            {"transition": t.key, "page": side, "origin": t.source},
        )


def _functionalities(transitions: list[Transition], window: int, seed: int, enhance: bool) -> Iterable[Item]:
    for t in transitions:
        element_id = parse_action(t.action).element_id
        if element_id is None:
            continue
        try:
            page = compress_around(t.observation_before, element_id, window).render()
        except ObservationError:  # the action names an element the page does not show
            continue
        key = canonical_key(page, f"[{element_id}] ") + t.url_before
        phrasing = pick_phrasing("element_functionality", key, seed, enhance)
        messages = element_functionality_messages(page, element_id, t.url_before, phrasing)
        yield Item(
            "element_functionality",
            key,
            messages,
            messages,
            (t.screenshot_before,),
            phrasing,
            {"transition": t.key, "element": element_id, "origin": t.source},
        )


def _state_transitions(
    transitions: list[Transition], window: int, seed: int, enhance: bool
) -> Iterable[Item]:
    for t in transitions:
        phrasing = pick_phrasing("state_transition", t.key, seed, enhance)
        messages = state_transition_messages(
            t.observation_before, t.action, url_before=t.url_before, phrasing=phrasing
        )
        request = state_transition_messages(
            t.observation_before, t.action, t.observation_after, t.url_before, t.url_after, phrasing
        )
        yield Item(
            "state_transition",
            t.key,
            messages,
            request,
            (t.screenshot_before, t.screenshot_after),
            phrasing,
            {"transition": t.key, "action": t.action, "origin": t.source},
        )


async def build_textui(
    transitions: Iterable[Transition],
    teacher: Teacher,
    out_dir: str | Path,
    *,
    kinds: Sequence[str] = KINDS,
    window: int = 10,
    seed: int = 0,
    enhance: bool = True,
    max_tokens: int | None = None,
    count: TokenCounter | None = None,
    tokenizer: str | None = None,
    on_progress: ProgressCallback = no_progress,
) -> BuildReport:
    """Ask the teacher every distinct question and write ``<out_dir>/<kind>.jsonl``, the rejects
    (``dropped.jsonl``) and the card; returns the report the card was written from."""
    transitions = list(transitions)
    items = textui_items(transitions, kinds, window=window, seed=seed, enhance=enhance)
    report = BuildReport(
        "textui",
        Path(out_dir),
        counts={k: 0 for k in KINDS if k in kinds},
        teacher=teacher.name,
        max_tokens=max_tokens,
        tokenizer=tokenizer,
        sources=sorted({t.source.split("#")[0] for t in transitions}),
        prompt_versions={k: TEMPLATES[k].version for k in KINDS if k in kinds},
    )
    answers = await _ask_all(teacher, items, seed, on_progress)
    dropped = []
    with DatasetWriter(out_dir, tuple(KINDS)) as writer:
        for item, answer in zip(items, answers, strict=True):
            row = _row(item, answer, teacher) if isinstance(answer, Answer) else None
            reason = None if row else answer.reason
            if row and over_budget(row["messages"], max_tokens, count):
                reason = f"longer than {max_tokens} tokens"
            if reason:
                report.dropped[reason] += 1
                dropped.append(
                    {
                        "kind": item.kind,
                        "reason": reason,
                        "source": item.source,
                        "detail": getattr(answer, "detail", ""),
                    }
                )
                continue
            assert row is not None
            if writer.add(item.kind, row):
                report.with_image += row["image"]
                if count is not None:
                    report.token_lengths.setdefault(item.kind, []).append(count(row["messages"]))
        report.counts.update(writer.counts)
        report.duplicates = writer.duplicates
        _write_dropped(Path(out_dir), dropped)
    write_card(report)
    return report


def _row(item: Item, answer: Answer, teacher: Teacher) -> dict[str, Any]:
    return {
        "messages": [*item.messages, {"role": "assistant", "content": answer.text}],
        "kind": item.kind,
        "prompt_version": TEMPLATES[item.kind].version,
        "phrasing": item.phrasing,
        "teacher": teacher.name,
        "image": answer.saw_image,
        "source": item.source,
    }


async def _ask_all(teacher: Teacher, items: list[Item], seed: int, on_progress: ProgressCallback) -> list:
    done = 0

    async def ask(index: int, item: Item):
        nonlocal done
        result = await teacher.answer(item.kind, item.request, item.screenshots, seed + index)
        done += 1
        on_progress(Progress(item.kind, done, len(items)))
        return result

    return await asyncio.gather(*(ask(i, item) for i, item in enumerate(items)))


def _write_dropped(directory: Path, dropped: list[dict[str, Any]]) -> None:
    path = directory / "dropped.jsonl"
    if not dropped:
        path.unlink(missing_ok=True)
        return
    with open(path, "w", encoding="utf-8") as out:
        for entry in dropped:
            out.write(json.dumps(entry, ensure_ascii=False) + "\n")
