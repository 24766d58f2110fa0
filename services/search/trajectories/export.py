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
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

from common.prompts import policy_messages, policy_reply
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
