"""One collected transition as data: its fields, its content hash, its JSONL form.

The JSONL export is the hand-off format of the collector (to world-model training, to other
machines), so it is versioned and validated on load: a line with a missing or mistyped field, or
whose ``content_hash`` does not match its content, is rejected with its line number. The schema is
documented in docs/architecture.md ("Transition JSONL").
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from collections.abc import Iterable, Iterator
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_serializer, field_validator

from common.actions import parse_action

SCHEMA = "websynth.transition.v1"


_ELEMENT_ID_RE = re.compile(r"^(\t*)\[(\d+)\] ", re.MULTILINE)


def content_hash(
    url_before: str, observation_before: str, action: str, url_after: str, observation_after: str
) -> str:
    """What makes two transitions the same: both pages, both URLs and the action, up to the ids.

    Chromium's accessibility ids are not stable: the same page loaded twice numbers its nodes
    differently. Before hashing, ids are renamed in order of first appearance (the page before,
    then ids new in the page after), and the action's element id with them, so the same step on
    the same page is one transition however Chromium numbered it. Timing is not part of it.
    """
    names: dict[str, str] = {}

    def rename(text: str) -> str:
        def sub(m: re.Match[str]) -> str:
            return f"{m.group(1)}[{names.setdefault(m.group(2), str(len(names)))}] "

        return _ELEMENT_ID_RE.sub(sub, text)

    before, after = rename(observation_before), rename(observation_after)
    parsed = parse_action(action)
    if parsed.element_id in names:
        action = str(replace(parsed, element_id=names[parsed.element_id]))
    elif parsed.element_id is not None:
        action = f"unmapped:{action}"  # an id the page does not show: keep it apart from renamed ids
    payload = json.dumps([url_before, before, action, url_after, after], ensure_ascii=False)
    return hashlib.sha256(payload.encode("utf-8")).hexdigest()


class TransitionRecord(BaseModel):
    """One (page, action, next page) triple with where and when it was seen."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_: Literal["websynth.transition.v1"] = Field(default=SCHEMA, alias="schema")
    run_id: str
    episode_index: int = Field(ge=0)
    step_index: int = Field(ge=0)
    start_url: str
    url_before: str
    observation_before: str
    action: str
    url_after: str
    observation_after: str
    duration_s: float = Field(ge=0)
    content_hash: str = Field(pattern=r"^[0-9a-f]{64}$")
    seen_count: int = Field(default=1, ge=1)
    created_at: datetime | None = None
    screenshot_before: bytes | None = None  # PNG; base64 in JSON
    screenshot_after: bytes | None = None

    @field_validator("screenshot_before", "screenshot_after", mode="before")
    @classmethod
    def _decode_png(cls, value: Any) -> Any:
        if isinstance(value, str):
            return base64.b64decode(value, validate=True)
        return value

    @field_serializer("screenshot_before", "screenshot_after")
    def _encode_png(self, value: bytes | None) -> str | None:
        return None if value is None else base64.b64encode(value).decode("ascii")

    @classmethod
    def observed(cls, **fields: Any) -> TransitionRecord:
        """A record of a step just seen, its hash computed here so no caller passes one that disagrees."""
        fields["content_hash"] = content_hash(
            fields["url_before"],
            fields["observation_before"],
            fields["action"],
            fields["url_after"],
            fields["observation_after"],
        )
        return cls(**fields)

    def expected_hash(self) -> str:
        return content_hash(
            self.url_before, self.observation_before, self.action, self.url_after, self.observation_after
        )

    def to_json(self) -> str:
        return self.model_dump_json(by_alias=True)


class TransitionFileError(ValueError):
    """A JSONL file that does not follow the transition schema; names the line and the problem."""


def write_jsonl(records: Iterable[TransitionRecord], path: str | Path) -> int:
    """Write one record per line (UTF-8); returns how many were written."""
    count = 0
    with open(path, "w", encoding="utf-8") as out:
        for record in records:
            out.write(record.to_json() + "\n")
            count += 1
    return count


def iter_jsonl(path: str | Path) -> Iterator[TransitionRecord]:
    """Read and validate a transition JSONL file line by line (blank lines are skipped)."""
    with open(path, encoding="utf-8") as src:
        for number, line in enumerate(src, start=1):
            if not line.strip():
                continue
            try:
                record = TransitionRecord.model_validate_json(line)
            except ValidationError as exc:
                problems = "; ".join(
                    f"{'.'.join(str(part) for part in err['loc']) or 'line'}: {err['msg']}"
                    for err in exc.errors()
                )
                raise TransitionFileError(f"{path}:{number}: not a {SCHEMA} record: {problems}") from None
            if record.content_hash != record.expected_hash():
                raise TransitionFileError(f"{path}:{number}: content_hash does not match the transition")
            yield record


def load_jsonl(path: str | Path) -> list[TransitionRecord]:
    return list(iter_jsonl(path))
