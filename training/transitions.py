"""Real transitions (page, action, next page) as the dataset builders read them, from any source.

Three sources give the same ``Transition``: the collector's Postgres rows (``TransitionStore``),
its JSONL export (``websynth.transition.v1``, ``collection.load_jsonl``), and a JSON list in the
WMA-Agents sample format of the shared fixtures (``observation``, ``current_action``,
``next_state_acctree``, ``url``, ``task_id``, ``step_idx``, ``objective``). That format has no
next URL: a step's next URL is the URL of the task's following step when that step starts on the
very page this one ended on, else unknown (``""``).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from collection.records import TransitionFileError, TransitionRecord, content_hash, iter_jsonl
from common.actions import ActionParseError, parse_action

_ELEMENT_ID = re.compile(r"^(\t*)\[(\d+)\] ", re.MULTILINE)


class SourceError(ValueError):
    """A transition source that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class Transition:
    url_before: str
    observation_before: str
    action: str  # canonical WebArena action
    url_after: str  # "" when the source does not know it
    observation_after: str
    objective: str = ""
    screenshot_before: bytes | None = None
    screenshot_after: bytes | None = None
    source: str = ""  # "run:<collection run id>" or "<file name>#<index>"

    @property
    def key(self) -> str:
        """The collector's content hash: equal for the same step however Chromium numbered ids."""
        return content_hash(
            self.url_before, self.observation_before, self.action, self.url_after, self.observation_after
        )


def canonical_key(*texts: str) -> str:
    """A digest of ``texts`` with element ids renamed in order of first appearance, so the same page
    (or page plus element) loaded twice, and numbered differently by Chromium, gives one key."""
    names: dict[str, str] = {}

    def rename(match: re.Match[str]) -> str:
        return f"{match.group(1)}[{names.setdefault(match.group(2), str(len(names)))}] "

    renamed = [_ELEMENT_ID.sub(rename, text) for text in texts]
    return hashlib.sha256("\x1e".join(renamed).encode("utf-8")).hexdigest()


def from_records(records: Iterable[TransitionRecord]) -> Iterator[Transition]:
    """The collector's records (from ``TransitionStore.records`` or ``load_jsonl``)."""
    for record in records:
        yield Transition(
            url_before=record.url_before,
            observation_before=record.observation_before,
            action=record.action,
            url_after=record.url_after,
            observation_after=record.observation_after,
            screenshot_before=record.screenshot_before,
            screenshot_after=record.screenshot_after,
            source=f"run:{record.run_id}",
        )


def wma_transitions(path: str | Path) -> list[Transition]:
    """Transitions of a WMA-Agents style JSON list (the shared fixtures' format; see module doc)."""
    path = Path(path)
    try:
        items = json.loads(path.read_text(encoding="utf-8"))
        steps = sorted(
            (item for item in items), key=lambda item: (str(item["task_id"]), int(item["step_idx"]))
        )
        by_step = {(str(s["task_id"]), int(s["step_idx"])): s for s in steps}
        out = []
        for index, item in enumerate(items):
            following = by_step.get((str(item["task_id"]), int(item["step_idx"]) + 1))
            after = item["next_state_acctree"]
            url_after = following["url"] if following and following["observation"] == after else ""
            out.append(
                Transition(
                    url_before=item["url"],
                    observation_before=item["observation"],
                    action=str(parse_action(item["current_action"])),
                    url_after=url_after,
                    observation_after=after,
                    objective=item.get("objective") or "",
                    source=f"{path.name}#{index}",
                )
            )
        return out
    except (OSError, ValueError, TypeError, KeyError, ActionParseError) as exc:
        raise SourceError(f"{path}: not a WMA-style transition list: {type(exc).__name__}: {exc}") from exc


def load_transitions(paths: Sequence[str | Path]) -> list[Transition]:
    """Transitions from files: ``.jsonl`` = the collector's export, ``.json`` = a WMA-style list."""
    out: list[Transition] = []
    for raw in paths:
        path = Path(raw)
        if not path.is_file():
            raise SourceError(f"no such transition file: {path}")
        if path.suffix == ".jsonl":
            try:
                out.extend(from_records(iter_jsonl(path)))
            except TransitionFileError as exc:
                raise SourceError(str(exc)) from exc
        else:
            out.extend(wma_transitions(path))
    return out
