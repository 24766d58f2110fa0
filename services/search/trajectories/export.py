"""Trajectories as chat-format SFT records (JSONL), one record per training step.

Each record's ``messages`` are the policy prompt exactly as the policy service builds it
(``common.prompts.policy_messages``: system + user) and the answer in the paper's format
(``common.prompts.policy_reply``: "Let's think step-by-step. ... In summary, the next action I
will perform is ```...```"). TRL's SFTTrainer reads the ``messages`` column as a conversational
dataset; LLaMA-Factory reads it with ``"formatting": "sharegpt"`` and the openai-style tags
(see docs/architecture.md). The other fields are metadata for filtering and tracing.

A step shared by several trajectories of one tree (the common prefix of valuable paths that part
below it; the go_back turn of a failed sibling beside several valuable children) gives the very
same chat each time. It is exported once, with the first trajectory's indices: a repeat adds no
information and would weight a tree's shallow steps by the number of targets below them. The
stored trajectories stay whole.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Iterator
from typing import IO, Any

from common.prompts import policy_messages, policy_reply
from services.search.trajectories.extract import Trajectory, TrajectoryStep

ROLES = ("system", "user", "assistant")


def step_messages(objective: str, step: TrajectoryStep) -> list[dict[str, str]]:
    prompt = policy_messages(objective, step.observation, step.url, step.history)
    return [*prompt, {"role": "assistant", "content": policy_reply(step.reasoning, step.action)}]


def messages_key(messages: list[dict[str, str]]) -> bytes:
    """A digest that is equal for equal chats (what the export de-duplicates on)."""
    return hashlib.sha256(json.dumps(messages, ensure_ascii=False, sort_keys=True).encode()).digest()


def sft_records(
    objective: str, trajectories: Iterable[Trajectory], **metadata: Any
) -> Iterator[dict[str, Any]]:
    """One record per distinct step (the trajectories are one tree's); ``metadata`` (job_id,
    task_id, ...) is copied into every record."""
    seen: set[bytes] = set()
    for t_index, traj in enumerate(trajectories):
        for s_index, step in enumerate(traj.steps):
            messages = step_messages(objective, step)
            key = messages_key(messages)
            if key in seen:
                continue
            seen.add(key)
            yield {
                "messages": messages,
                **metadata,
                "kind": traj.kind,
                "trajectory_index": t_index,
                "step_index": s_index,
                "node_path": list(traj.node_path),
                "node_id": step.node_id,
                "action": step.action,
                "value": traj.value,
            }


def validate_record(record: dict[str, Any]) -> None:
    """Raise ValueError unless ``record`` is a system/user/assistant chat with text contents."""
    messages = record.get("messages")
    if not isinstance(messages, list) or [m.get("role") for m in messages] != list(ROLES):
        raise ValueError("messages must be exactly system, user, assistant")
    for m in messages:
        if set(m) != {"role", "content"} or not isinstance(m["content"], str) or not m["content"].strip():
            raise ValueError(f"{m.get('role')} message needs a non-empty string content and no other keys")


def write_jsonl(records: Iterable[dict[str, Any]], out: IO[str]) -> int:
    """Write one JSON object per line (UTF-8 text, not ASCII-escaped); returns the count."""
    count = 0
    for record in records:
        validate_record(record)
        out.write(json.dumps(record, ensure_ascii=False) + "\n")
        count += 1
    return count


def jsonl_lines(records: Iterable[dict[str, Any]]) -> Iterator[str]:
    """The lines of ``write_jsonl``, for a streamed HTTP response."""
    for record in records:
        validate_record(record)
        yield json.dumps(record, ensure_ascii=False) + "\n"
