"""The card written beside every dataset build: ``README.md`` in the Hugging Face dataset-card
format (YAML front matter: ``configs`` naming each file, ``dataset_info`` with each file's row
count) and ``dataset_info.json``, the entry LLaMA-Factory reads to load the same files.

The body says what a reader needs to trust or reproduce the data: rows per kind, what was dropped
and why, duplicates, the teacher, the prompt versions, the sources, token lengths.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from training.records import write_json_atomic

SHAREGPT_TAGS = {
    "role_tag": "role",
    "content_tag": "content",
    "user_tag": "user",
    "assistant_tag": "assistant",
    "system_tag": "system",
}


@dataclass
class BuildReport:
    """What one dataset build wrote and why it left things out."""

    name: str  # textui | world_model | trajectories
    directory: Path
    counts: dict[str, int] = field(default_factory=dict)  # rows written per kind (= per file)
    dropped: Counter[str] = field(default_factory=Counter)  # reason -> count
    duplicates: int = 0
    sources: list[str] = field(default_factory=list)
    prompt_versions: dict[str, str] = field(default_factory=dict)
    teacher: str | None = None
    with_image: int = 0  # rows whose teacher saw a screenshot
    token_lengths: dict[str, list[int]] = field(default_factory=dict)
    max_tokens: int | None = None
    tokenizer: str | None = None

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def file(self, kind: str) -> Path:
        return self.directory / f"{kind}.jsonl"


def percentile(values: list[int], q: float) -> int:
    """Nearest-rank percentile (``q`` in (0, 100]) of a non-empty list."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def write_card(report: BuildReport) -> Path:
    """Write ``README.md`` and ``dataset_info.json`` into the build's directory; returns the card."""
    kinds = [k for k, n in report.counts.items() if n]
    front = {
        "configs": [
            {"config_name": k, "data_files": [{"split": "train", "path": f"{k}.jsonl"}]} for k in kinds
        ],
        "dataset_info": [
            {"config_name": k, "splits": [{"name": "train", "num_examples": report.counts[k]}]} for k in kinds
        ],
        "task_categories": ["text-generation"],
        "language": ["en"],
        "tags": ["websynthesis", "web-agents", "sft", report.name],
    }
    card = report.directory / "README.md"
    write_json_atomic(card, f"---\n{yaml.safe_dump(front, sort_keys=False)}---\n\n{_body(report)}")
    info = {
        f"websynth_{report.name}_{k}": {
            "file_name": f"{k}.jsonl",
            "formatting": "sharegpt",
            "columns": {"messages": "messages"},
            "tags": SHAREGPT_TAGS,
        }
        for k in kinds
    }
    write_json_atomic(report.directory / "dataset_info.json", json.dumps(info, indent=2) + "\n")
    return card


def _body(report: BuildReport) -> str:
    lines = [
        f"# WebSynthesis {report.name} dataset",
        "",
        "Chat-format JSONL (a `messages` column: system, user, assistant), one file per kind. Each",
        "row's prompt is exactly what the serving prompt builder makes, so a model trained on it is",
        "served unchanged. Built by `websynth dataset` (see the project's docs/architecture.md).",
        "",
        "| kind | rows |",
        "|---|---|",
        *(f"| {k} | {n} |" for k, n in report.counts.items()),
        f"| **total** | {report.total} |",
        "",
        f"Duplicates dropped (same chat): {report.duplicates}.",
    ]
    if report.dropped:
        lines += ["", "Dropped, by reason:", ""]
        lines += [f"- {reason}: {n}" for reason, n in report.dropped.most_common()]
    if report.teacher:
        lines += [
            "",
            f"Teacher: `{report.teacher}`; rows whose teacher saw a screenshot: {report.with_image}.",
        ]
    if report.prompt_versions:
        lines += [
            "",
            "Prompt versions: " + ", ".join(f"{k} `{v}`" for k, v in report.prompt_versions.items()) + ".",
        ]
    if report.max_tokens:
        lines += ["", f"Fitted to {report.max_tokens} tokens under the tokenizer `{report.tokenizer}`."]
    if report.token_lengths:
        lines += ["", "Tokens per row (whole chat, chat template applied):", "", "| kind | p50 | p90 | max |"]
        lines += ["|---|---|---|---|"]
        for kind, values in report.token_lengths.items():
            if values:
                lines.append(
                    f"| {kind} | {percentile(values, 50)} | {percentile(values, 90)} | {max(values)} |"
                )
    if report.sources:
        shown = report.sources[:20]
        more = f" and {len(report.sources) - 20} more" if len(report.sources) > 20 else ""
        lines += ["", "Sources: " + ", ".join(f"`{s}`" for s in shown) + more + "."]
    return "\n".join(lines) + "\n"
