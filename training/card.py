"""The card written beside every dataset build and every SFT export: ``README.md`` in the Hugging
Face dataset-card format (YAML front matter: ``configs`` naming each file, ``dataset_info`` with
each file's row count) and ``dataset_info.json``, the entry LLaMA-Factory reads to load the same
files.

The body says what a reader needs to trust or reproduce the data: rows per kind, what was dropped
and why, duplicates, the teacher, the prompt versions, the search thresholds, the sources, token
lengths. A build writes one file per kind (``<kind>.jsonl``); an export (``export_card``) writes
one file holding both kinds, named in ``files``.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from training.records import write_json_atomic

if TYPE_CHECKING:
    from services.search.trajectories import ExportStats

CARD_TAG = "websynthesis"  # in every card's tags: a README.md without it is not ours to overwrite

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
    duplicates: int | None = 0  # None: not counted (an export sends a shared step once, see sft_records)
    sources: list[str] = field(default_factory=list)
    prompt_versions: dict[str, str] = field(default_factory=dict)
    teacher: str | None = None
    with_image: int = 0  # rows whose teacher saw a screenshot
    token_lengths: dict[str, list[int]] = field(default_factory=dict)
    max_tokens: int | None = None
    tokenizer: str | None = None
    files: dict[str, str] = field(default_factory=dict)  # config -> file (default: <kind>.jsonl each)
    thresholds: dict[str, list[Any]] = field(default_factory=dict)  # job-spec knob -> values in the sources
    built_by: str = "`websynth dataset`"
    notes: list[str] = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def file(self, kind: str) -> Path:
        return self.directory / f"{kind}.jsonl"


def percentile(values: list[int], q: float) -> int:
    """Nearest-rank percentile (``q`` in (0, 100]) of a non-empty list."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def _files(report: BuildReport) -> dict[str, tuple[str, int]]:
    """config -> (file name, rows) of what the card describes."""
    if report.files:
        return {config: (name, report.total) for config, name in report.files.items()}
    return {k: (f"{k}.jsonl", n) for k, n in report.counts.items() if n}


def card_conflict(directory: Path) -> str | None:
    """Why a card may not be written into ``directory`` (a README.md that is not a card of ours)."""
    card = directory / "README.md"
    if not card.exists():
        return None
    text = card.read_text(encoding="utf-8", errors="replace")
    front = text.split("---", 2)[1] if text.startswith("---") and text.count("---") >= 2 else ""
    try:
        tags = (yaml.safe_load(front) or {}).get("tags", []) if front else []
    except yaml.YAMLError:
        tags = []
    if isinstance(tags, list) and CARD_TAG in tags:
        return None
    return f"{card} exists and is not a WebSynthesis dataset card; write the export into another folder"


def render_card(report: BuildReport) -> tuple[str, dict[str, Any]]:
    """The card's text (``README.md``) and its ``dataset_info.json`` entries, written nowhere
    (the REST export hands them out; ``write_card`` writes them)."""
    files = _files(report)
    front = {
        "configs": [
            {"config_name": c, "data_files": [{"split": "train", "path": name}]}
            for c, (name, _) in files.items()
        ],
        "dataset_info": [
            {"config_name": c, "splits": [{"name": "train", "num_examples": n}]}
            for c, (_, n) in files.items()
        ],
        "task_categories": ["text-generation"],
        "language": ["en"],
        "tags": [CARD_TAG, "web-agents", "sft", report.name],
    }
    text = f"---\n{yaml.safe_dump(front, sort_keys=False)}---\n\n{_body(report)}"
    entries = {
        f"websynth_{report.name}_{c}": {
            "file_name": name,
            "formatting": "sharegpt",
            "columns": {"messages": "messages"},
            "tags": SHAREGPT_TAGS,
        }
        for c, (name, _) in files.items()
    }
    return text, entries


def write_card(report: BuildReport) -> Path:
    """Write ``README.md`` and ``dataset_info.json`` into the build's directory; returns the card.

    Entries of an existing ``dataset_info.json`` for other datasets are kept (LLaMA-Factory reads
    one such file listing every dataset of a folder)."""
    text, entries = render_card(report)
    card = report.directory / "README.md"
    write_json_atomic(card, text)
    info_path = report.directory / "dataset_info.json"
    info: dict[str, Any] = {}
    if report.files and info_path.exists():
        try:
            loaded = json.loads(info_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            loaded = {}
        info = loaded if isinstance(loaded, dict) else {}
    info.update(entries)
    write_json_atomic(info_path, json.dumps(info, indent=2) + "\n")
    return card


THRESHOLD_KNOBS = ("trajectory_threshold", "value_threshold", "failure_threshold", "closing_step", "comparer")


def export_report(
    output: Path,
    stats: ExportStats,
    *,
    job_settings: Mapping[str, Mapping[str, Any]],
    tokenizer: str | None = None,
    max_tokens: int | None = None,
    built_by: str = "`websynth export` (one file, both kinds: filter on the `kind` column)",
) -> BuildReport:
    """What the card of one SFT export (``output``, written by ``fit_records``) says; the
    thresholds are the source jobs' settings (``job_settings``: job id -> stored spec)."""
    thresholds: dict[str, list[Any]] = {}
    for settings in job_settings.values():
        for knob in THRESHOLD_KNOBS:
            if knob in settings and settings[knob] not in thresholds.setdefault(knob, []):
                thresholds[knob].append(settings[knob])
    report = BuildReport(
        "export",
        output.parent,
        counts={k: stats.counts.get(k, 0) for k in ("valuable", "rollback")},
        dropped=Counter(stats.dropped),
        sources=list(stats.jobs),
        prompt_versions={f"policy ({n} rows)": v for v, n in stats.policy_versions.items()},
        token_lengths=stats.token_lengths,
        max_tokens=max_tokens,
        tokenizer=tokenizer,
        files={output.stem: output.name},
        thresholds=thresholds,
        built_by=built_by,
        duplicates=None,
    )
    if stats.unfinished:
        unfinished = (
            "trajectories that do not end in stop (unfinished; `websynth export --unfinished` keeps them)"
        )
        report.dropped[unfinished] += stats.unfinished
    if stats.fitted:
        report.notes.append(f"Rows whose page text was cut to fit: {stats.fitted} (`fitted: true`).")
    if not max_tokens:
        longest = stats.longest_tokens
        report.notes.append(
            f"Longest row: {longest} tokens; set the trainer's max_length at least this high "
            "(or export with --max-tokens to fit every row)."
            if longest is not None
            else f"Longest row: {stats.longest_chars} characters (`export --tokenizer` counts tokens)."
        )
    return report


def export_card(
    output: Path,
    stats: ExportStats,
    *,
    job_settings: Mapping[str, Mapping[str, Any]],
    tokenizer: str | None = None,
    max_tokens: int | None = None,
) -> Path:
    """Write the card of one SFT export beside it (see ``export_report``); returns the card."""
    return write_card(
        export_report(output, stats, job_settings=job_settings, tokenizer=tokenizer, max_tokens=max_tokens)
    )


def _body(report: BuildReport) -> str:
    lines = [
        f"# WebSynthesis {report.name} dataset",
        "",
        "Chat-format JSONL (a `messages` column: system, user, assistant), "
        + ("one file holding every kind." if report.files else "one file per kind.")
        + " Each",
        "row's prompt is exactly what the serving prompt builder makes, so a model trained on it is",
        f"served unchanged. Built by {report.built_by}; see the project's docs/architecture.md.",
        "",
        "| kind | rows |",
        "|---|---|",
        *(f"| {k} | {n} |" for k, n in report.counts.items()),
        f"| **total** | {report.total} |",
    ]
    if report.duplicates is not None:
        lines += ["", f"Duplicates dropped (same chat): {report.duplicates}."]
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
    if report.thresholds:
        lines += ["", "Search and extraction settings of the source jobs (`common/job_spec.py`):", ""]
        lines += ["| knob | values |", "|---|---|"]
        lines += [f"| {k} | {', '.join(str(v) for v in vs)} |" for k, vs in report.thresholds.items()]
    if report.token_lengths:
        lines += ["", "Tokens per row (whole chat, chat template applied):", ""]
        lines += ["| kind | rows | p50 | p90 | p99 | max |", "|---|---|---|---|---|---|"]
        for kind, values in report.token_lengths.items():
            if values:
                lines.append(
                    f"| {kind} | {len(values)} | {percentile(values, 50)} | {percentile(values, 90)} "
                    f"| {percentile(values, 99)} | {max(values)} |"
                )
    lines += [*(["", *report.notes] if report.notes else [])]
    if report.sources:
        shown = report.sources[:20]
        more = f" and {len(report.sources) - 20} more" if len(report.sources) > 20 else ""
        lines += ["", "Sources: " + ", ".join(f"`{s}`" for s in shown) + more + "."]
    return "\n".join(lines) + "\n"
