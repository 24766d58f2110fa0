"""Trajectories as a job stores them, and as chat-format SFT records (JSONL), one per training step.

Each step's ``messages`` are the policy prompt exactly as the policy service builds it
(``common.prompts.policy_messages``: system + user) and the answer in the paper's format
(``common.prompts.policy_reply``: "Let's think step-by-step. ... In summary, the next action I
will perform is ```...```"). TRL's SFTTrainer reads the ``messages`` column as a conversational
dataset; LLaMA-Factory reads it with ``"formatting": "sharegpt"`` and the openai-style tags
(see docs/architecture.md). The other fields are metadata for filtering and tracing.

``sft_records`` is the one record builder (the REST export, the CLI's export and the demo all go
through it). A step shared by several trajectories of one tree (the common prefix of valuable
paths that part below it; the go_back turn of a failed sibling beside several valuable children)
gives the very same chat each time: it is exported once, with the first trajectory's indices. A
repeat adds no information and would weight a tree's shallow steps by the number of targets
below them. The stored trajectories stay whole.

``fit_records`` is the one export fitter (the REST export with ``max_tokens`` and the CLI's
``export --max-tokens N --tokenizer PATH`` both run it): each record is cut to N tokens by
``common.prompts.fit.fit_policy_chat`` (page text line by line, earlier pages first, then the
current page's far end; never the system prompt, the objective or the assistant turn), a record
that cannot fit is dropped and counted, and ``ExportStats`` keeps what a dataset card and a
trainer's ``max_length`` need: records per kind, token (or character) lengths, source jobs.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from common.prompts import POLICY, policy_messages, policy_reply
from common.prompts.fit import FitError, TokenCounter, fit_policy_chat
from services.search.trajectories.extract import Trajectory, TrajectoryStep


def step_messages(objective: str, step: TrajectoryStep) -> list[dict[str, str]]:
    prompt = policy_messages(objective, step.observation, step.url, step.history)
    return [*prompt, {"role": "assistant", "content": policy_reply(step.reasoning, step.action)}]


def trajectory_rows(objective: str, trajectories: Iterable[Trajectory]) -> list[dict[str, Any]]:
    """What a job stores of its trajectories (the ``trajectories`` table's columns): each step
    as its chat, ready for export."""
    return [
        {
            "ordinal": ordinal,
            "kind": traj.kind,
            "node_path": list(traj.node_path),
            "value": traj.value,
            "finished": traj.finished,
            "messages": [
                {"node_id": step.node_id, "action": step.action, "messages": step_messages(objective, step)}
                for step in traj.steps
            ],
        }
        for ordinal, traj in enumerate(trajectories)
    ]


def messages_key(messages: list[dict[str, str]]) -> bytes:
    """A digest that is equal for equal chats (what the export de-duplicates on)."""
    return hashlib.sha256(json.dumps(messages, ensure_ascii=False, sort_keys=True).encode()).digest()


def sft_records(rows: Iterable[Mapping[str, Any]], **metadata: Any) -> Iterator[dict[str, Any]]:
    """One job's stored trajectories (``trajectory_rows``), one record per distinct step, in order;
    ``metadata`` (job_id, task_id, ...) is copied into every record."""
    seen: set[bytes] = set()
    for row in rows:
        for step_index, step in enumerate(row["messages"]):
            key = messages_key(step["messages"])
            if key in seen:
                continue
            seen.add(key)
            yield {
                "messages": step["messages"],
                **metadata,
                "kind": row["kind"],
                "trajectory_index": row["ordinal"],
                "step_index": step_index,
                "node_path": list(row["node_path"]),
                "node_id": step["node_id"],
                "action": step["action"],
                "value": row["value"],
            }


def jsonl_line(record: dict[str, Any]) -> str:
    """One record as a JSON Lines line (UTF-8 text, not ASCII-escaped)."""
    return json.dumps(record, ensure_ascii=False) + "\n"


@dataclass
class ExportStats:
    """What one export wrote and left out (the dataset card's numbers and the REST headers)."""

    counts: Counter[str] = field(default_factory=Counter)  # kind -> records written
    token_lengths: dict[str, list[int]] = field(default_factory=dict)  # kind -> tokens per record
    longest_chars: int = 0  # the longest record's characters (all turns' contents)
    dropped: Counter[str] = field(default_factory=Counter)  # reason -> records not written
    fitted: int = 0  # records whose page text was cut to fit
    unfinished: int = 0  # trajectories left out because they do not end in stop
    jobs: dict[str, None] = field(default_factory=dict)  # source job ids, in order
    policy_versions: Counter[str] = field(default_factory=Counter)  # policy prompt version -> records

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    @property
    def longest_tokens(self) -> int | None:
        lengths = [n for values in self.token_lengths.values() for n in values]
        return max(lengths) if lengths else None


def _policy_version(messages: list[Mapping[str, Any]]) -> str:
    """The policy prompt version a record was built with: the current one when its system turn is
    the current text, else "other" (a job run with an earlier version of the prompt)."""
    return POLICY.version if messages and messages[0].get("content") == POLICY.system else "other"


def fit_records(
    records: Iterable[dict[str, Any]],
    stats: ExportStats,
    *,
    max_tokens: int | None = None,
    count: TokenCounter | None = None,
) -> Iterator[dict[str, Any]]:
    """``records`` (``sft_records``), each fitted into ``max_tokens`` under ``count`` when both are
    given (``fitted: true`` on a record that was cut), with ``tokens`` (the whole chat's length)
    when ``count`` is given; ``stats`` counts as it goes."""
    if max_tokens is not None and count is None:
        raise ValueError("fitting to max_tokens needs a token counter (a tokenizer)")
    for record in records:
        messages = record["messages"]
        if max_tokens is not None and count is not None:
            try:
                fitted = fit_policy_chat(messages, max_tokens=max_tokens, count=count)
            except FitError as exc:
                stats.dropped[f"not a policy record this version can cut ({exc})"] += 1
                continue
            if fitted is None:
                stats.dropped[f"cannot fit in {max_tokens} tokens"] += 1
                continue
            if fitted != messages:
                stats.fitted += 1
                record = {**record, "messages": fitted, "fitted": True}
        kind = str(record.get("kind", ""))
        if count is not None:
            tokens = count(record["messages"])
            record = {**record, "tokens": tokens}
            stats.token_lengths.setdefault(kind, []).append(tokens)
        stats.counts[kind] += 1
        stats.longest_chars = max(stats.longest_chars, sum(len(m["content"]) for m in record["messages"]))
        stats.policy_versions[_policy_version(record["messages"])] += 1
        if record.get("job_id"):
            stats.jobs[str(record["job_id"])] = None
        yield record
