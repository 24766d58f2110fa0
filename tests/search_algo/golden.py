"""The golden tree of the example task: the search is deterministic, so a stored tree is a cheap
check of the whole behaviour (selection, expansion, the URL cache, the roles, the example site).

A node is stored with every field the search sets, its page as a digest (the pages are the
example site's, byte for byte, and would make the file large). ``canonical`` turns either a
``Tree`` or the nodes of the REST tree / the demo's ``tree.json`` into that form.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).resolve().parent / "test_data" / "example_task_tree.json"
FIELDS = (
    "id", "parent_id", "depth", "action", "reasoning", "url", "score", "reason", "reward_value", "value",
    "visits", "terminal", "terminal_reason", "expanded", "unexpandable_reason",
)  # fmt: skip


def canonical(nodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Nodes in id order, each with ``FIELDS`` and ``page_sha256`` (16 hex digits of its page)."""
    out = []
    for node in sorted(nodes, key=lambda n: n["id"]):
        row = {name: node[name] for name in FIELDS}
        row["value"] = round(row["value"], 12)
        row["page_sha256"] = hashlib.sha256(node["observation"].encode()).hexdigest()[:16]
        out.append(row)
    return out


def flatten(root: dict[str, Any]) -> list[dict[str, Any]]:
    """The nodes of a nested tree (the demo's ``tree.json``), children included."""
    stack, nodes = [root], []
    while stack:
        node = stack.pop()
        nodes.append(node)
        stack.extend(node["children"])
    return nodes


def load_golden() -> dict[str, Any]:
    return json.loads(GOLDEN.read_text(encoding="utf-8"))


def write_golden(settings: dict[str, Any], nodes: list[dict[str, Any]]) -> None:
    """Rewrite the golden file (only by hand, after a change meant to alter the tree)."""
    document = {"settings": settings, "nodes": canonical(nodes)}
    GOLDEN.write_text(json.dumps(document, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
