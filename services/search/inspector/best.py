"""Which trajectory of a job is "the best": the one rule ``websynth show``, the demo and the page share.

The most valuable extracted valuable trajectory (then the shortest); when the search extracted
none, the tree's best line: from the root, the highest-valued non-failed child each step (ties:
more visits, then the older node).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

Row = Mapping[str, Any]


def best_line(nodes: Sequence[Row]) -> list[Row]:
    """The principal line of a tree, root first; failed children are never part of it."""
    children: dict[int | None, list[Row]] = {}
    for node in nodes:
        children.setdefault(node["parent_id"], []).append(node)
    roots = children.get(None, [])
    path: list[Row] = []
    current = roots[0] if roots else None
    while current is not None:
        path.append(current)
        options = [c for c in children.get(current["id"], []) if c.get("terminal_reason") != "failed"]
        current = max(options, key=lambda c: (c["value"], c["visits"], -c["id"]), default=None)
    return path


def best_valuable(valuable: Sequence[Row]) -> Row | None:
    """The valuable trajectory with the highest value, then the fewest steps (nodes)."""
    if not valuable:
        return None
    return max(valuable, key=lambda t: (t["value"], -len(t["node_path"])))
