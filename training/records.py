"""Chat-format dataset files: one JSON object per line with a ``messages`` column, and what is
checked about them.

Every dataset this package writes, and every file the trainer reads, is such a file: TRL's
``SFTTrainer`` and LLaMA-Factory (``formatting: sharegpt``) read it as it is. A row's ``messages``
are system/user turns as the serving prompt builder makes them, then one assistant turn; the other
columns are metadata (``kind``, ``id``, ``prompt_version``, ``source``, ...). Files are written
under a temporary name and renamed into place when complete, so a failed build never leaves a
half-written dataset behind.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

ROLES = ("system", "user", "assistant")


def over_budget(messages: list[dict[str, Any]], max_tokens: int | None, count: Any) -> bool:
    """True when a token budget is set and the whole chat does not fit it (``fit_whole``)."""
    from common.prompts.fit import fit_whole

    return (
        max_tokens is not None
        and count is not None
        and fit_whole(messages, max_tokens=max_tokens, count=count) is None
    )


class RecordError(ValueError):
    """A record that is not a usable chat; the message says what is wrong."""


def messages_key(messages: list[dict[str, Any]]) -> str:
    """Equal for equal chats: what rows are de-duplicated on, and the row's ``id``."""
    return hashlib.sha256(json.dumps(messages, ensure_ascii=False, sort_keys=True).encode()).hexdigest()


def check_chat(messages: Any) -> None:
    """Raise ``RecordError`` unless ``messages`` is a text chat ending in a non-empty assistant turn."""
    if not isinstance(messages, list) or len(messages) < 2:
        raise RecordError("messages must be a list of at least two turns (a prompt and the answer)")
    for i, message in enumerate(messages):
        if not isinstance(message, dict) or message.get("role") not in ROLES:
            raise RecordError(f"turn {i} must be an object with role system, user or assistant")
        if not isinstance(message.get("content"), str):
            raise RecordError(f"turn {i} ({message['role']}) must have a text content")
    if messages[-1]["role"] != "assistant" or not messages[-1]["content"].strip():
        raise RecordError("the last turn must be a non-empty assistant answer (what the loss is on)")
    if all(m["role"] == "assistant" for m in messages):
        raise RecordError("the chat has no prompt before its answer")


def read_chat_jsonl(path: str | Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """(line number, record) for each non-blank line; ``RecordError`` names the line at fault."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as src:
            for number, line in enumerate(src, start=1):
                if not line.strip():
                    continue
                try:
                    record = json.loads(line)
                except json.JSONDecodeError as exc:
                    raise RecordError(f"{path}:{number}: not JSON ({exc.msg})") from None
                if not isinstance(record, dict):
                    raise RecordError(f"{path}:{number}: a record must be a JSON object")
                try:
                    check_chat(record.get("messages"))
                except RecordError as exc:
                    raise RecordError(f"{path}:{number}: {exc}") from None
                yield number, record
    except OSError as exc:
        raise RecordError(f"cannot read {path}: {exc.strerror or exc}") from exc


class DatasetWriter:
    """Writes ``<dir>/<kind>.jsonl`` files, dropping rows whose chat was already written.

    Use as a context manager: on success the files are renamed into place; on an exception the
    temporary files are removed and nothing of this build is left in ``dir``.
    """

    def __init__(self, directory: str | Path, kinds: tuple[str, ...] = ()) -> None:
        self.directory = Path(directory)
        self.kinds = kinds  # files of an earlier build that this one writes no rows for are removed
        self.counts: Counter[str] = Counter()
        self.duplicates = 0
        self._seen: set[str] = set()
        self._files: dict[str, Any] = {}

    def __enter__(self) -> DatasetWriter:
        self.directory.mkdir(parents=True, exist_ok=True)
        return self

    def add(self, kind: str, row: dict[str, Any]) -> bool:
        """Write ``row`` (its ``id`` is set from its messages) unless its chat is a duplicate."""
        check_chat(row["messages"])
        key = messages_key(row["messages"])
        if key in self._seen:
            self.duplicates += 1
            return False
        self._seen.add(key)
        if kind not in self._files:
            self._files[kind] = open(self._temporary(kind), "w", encoding="utf-8")  # noqa: SIM115
        self._files[kind].write(json.dumps({"id": key[:16], **row}, ensure_ascii=False) + "\n")
        self.counts[kind] += 1
        return True

    def path(self, kind: str) -> Path:
        return self.directory / f"{kind}.jsonl"

    def _temporary(self, kind: str) -> Path:
        return self.directory / f".{kind}.jsonl.partial"

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for name, handle in self._files.items():
            handle.close()
            if kind is None:
                os.replace(self._temporary(name), self.path(name))
            else:
                self._temporary(name).unlink(missing_ok=True)
        if kind is None:
            for name in set(self.kinds) - set(self._files):
                self.path(name).unlink(missing_ok=True)


def write_json_atomic(path: Path, text: str) -> None:
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, path)
