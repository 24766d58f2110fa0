"""The SFT record contract, as a check the export tests apply to what the export writes."""

from __future__ import annotations

from typing import Any

ROLES = ("system", "user", "assistant")


def validate_record(record: dict[str, Any]) -> None:
    """Raise ValueError unless ``record`` is a system/user/assistant chat with text contents
    (what TRL's SFTTrainer and LLaMA-Factory's sharegpt format need)."""
    messages = record.get("messages")
    if not isinstance(messages, list) or [m.get("role") for m in messages] != list(ROLES):
        raise ValueError("messages must be exactly system, user, assistant")
    for m in messages:
        if set(m) != {"role", "content"} or not isinstance(m["content"], str) or not m["content"].strip():
            raise ValueError(f"{m.get('role')} message needs a non-empty string content and no other keys")
