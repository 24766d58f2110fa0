"""Stage-2 behaviour-cloning data: the valuable and rollback steps of ``websynth export`` files.

Each export line is a policy record (``policy_messages`` + ``policy_reply``) with metadata. They
are checked, filtered (kinds, a minimum value), de-duplicated across files (one chat once, also
across jobs), and with a token budget fitted by ``common.prompts.fit.fit_policy_chat`` (earlier
pages cut first, then the current page's far end; a record that cannot fit is dropped and
counted). Rows keep the export's metadata and go to ``valuable.jsonl`` and ``rollback.jsonl``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from common.prompts import POLICY
from common.prompts.fit import FitError, TokenCounter, fit_policy_chat, parse_policy_chat
from training.card import BuildReport, write_card
from training.progress import Progress, ProgressCallback, no_progress
from training.records import DatasetWriter, RecordError, read_chat_jsonl

KINDS = ("valuable", "rollback")


def build_trajectories(
    exports: Sequence[str | Path],
    out_dir: str | Path,
    *,
    kinds: Sequence[str] = KINDS,
    min_value: float | None = None,
    max_tokens: int | None = None,
    count: TokenCounter | None = None,
    tokenizer: str | None = None,
    on_progress: ProgressCallback = no_progress,
) -> BuildReport:
    """Write ``<out_dir>/{valuable,rollback}.jsonl`` and the card; ``RecordError`` for a bad file."""
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        raise ValueError(f"unknown trajectory kinds {unknown}; choose from {list(KINDS)}")
    records = [(path, number, record) for path in exports for number, record in read_chat_jsonl(path)]
    report = BuildReport(
        "trajectories",
        Path(out_dir),
        counts={k: 0 for k in kinds},
        max_tokens=max_tokens,
        tokenizer=tokenizer,
        prompt_versions={"policy": POLICY.version},
    )
    jobs: set[str] = set()
    with DatasetWriter(out_dir, KINDS) as writer:
        for done, (path, number, record) in enumerate(records, start=1):
            on_progress(Progress("trajectories", done, len(records)))
            kind = record.get("kind")
            if kind not in KINDS:
                raise RecordError(
                    f"{path}:{number}: kind {kind!r} is not valuable or rollback (an export line?)"
                )
            if kind not in kinds:
                report.dropped[f"kind {kind} not wanted"] += 1
                continue
            if min_value is not None and float(record.get("value", 0.0)) < min_value:
                report.dropped[f"value below {min_value}"] += 1
                continue
            messages = record["messages"]
            try:
                parse_policy_chat(messages)
            except FitError as exc:
                raise RecordError(f"{path}:{number}: {exc}") from None
            if max_tokens is not None and count is not None:
                fitted = fit_policy_chat(messages, max_tokens=max_tokens, count=count)
                if fitted is None:
                    report.dropped[f"cannot fit in {max_tokens} tokens"] += 1
                    continue
                record = {**record, "messages": fitted, "fitted": fitted != messages}
            if writer.add(kind, {k: v for k, v in record.items() if k != "id"}):
                jobs.add(str(record.get("job_id", Path(path).name)))
                if count is not None:
                    report.token_lengths.setdefault(kind, []).append(count(record["messages"]))
        report.counts.update(writer.counts)
        report.duplicates = writer.duplicates
    report.sources = sorted(jobs)
    write_card(report)
    return report
