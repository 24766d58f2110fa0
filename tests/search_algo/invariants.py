"""The tree invariants WebMCTS promises after every batch, and ``drive``: a search that checks them."""

from __future__ import annotations

import asyncio
import math
from collections import Counter

from services.search.mcts import MCTSConfig, SearchProgress, TerminalReason, Tree, search

from .site import OBJECTIVE, scripted_models


def check_tree(tree: Tree, config: MCTSConfig, selections: Counter[int]) -> None:
    """Raise AssertionError naming the first broken invariant.

    ``selections[id]`` is how many iterations selected node ``id`` (from the reports).
    """
    ids = sorted(n.id for n in tree)
    assert ids == list(range(len(tree))), f"ids not sequential: {ids}"
    for node in tree:
        kids = tree.children(node.id)
        assert [c.id for c in kids] == sorted(c.id for c in kids), f"children of {node.id} out of order"
        for c in kids:
            assert c.parent_id == node.id and c.depth == node.depth + 1, f"bad link {node.id}->{c.id}"
        if node.parent_id is None:
            assert node.id == 0 and node.depth == 0
        else:
            assert node.id in tree[node.parent_id].children, f"{node.id} missing from its parent"
            assert node.id > node.parent_id
        assert node.depth <= config.max_depth, f"node {node.id} at depth {node.depth}"

        counted = [c for c in kids if c.counted]
        if counted:
            mean = sum(c.visits * c.value for c in counted) / sum(c.visits for c in counted)
            assert math.isclose(node.value, mean, abs_tol=1e-9), (
                f"value of {node.id} is not the weighted mean"
            )
        else:
            assert node.value == (node.reward_value or 0.0), f"leaf {node.id} value is not its reward"

        base = 1 if node.parent_id is not None and node.counted else 0
        expected = base + selections[node.id] + sum(c.visits - 1 for c in counted)
        assert node.visits == expected, f"visits of {node.id}: {node.visits} != {expected}"

        if node.terminal:
            assert not node.expanded and not kids, f"terminal {node.id} was expanded"
            assert node.terminal_reason in set(TerminalReason), node.terminal_reason
        if node.terminal_reason == TerminalReason.GOAL:
            assert node.reward_value is not None and node.reward_value >= config.value_threshold
        if node.terminal_reason == TerminalReason.STOP:
            assert node.action is not None and node.action.startswith("stop")
        if node.terminal_reason == TerminalReason.MAX_DEPTH:
            assert node.depth == config.max_depth
        if node.failed:
            assert node.visits == 0 and node.reason, f"failed {node.id} without a reason"
        if node.depth == config.max_depth:
            assert node.terminal, f"node {node.id} at max depth is not a leaf"
        if node.unexpandable_reason is not None:
            assert node.unexpandable_reason.strip()
    assert tree.root.visits == sum(selections.values())


def run(coro):
    return asyncio.run(coro)


async def drive(site, config, models=None, cache=None, check=True, tree=None, start=0):
    """``mcts.search`` with an on-batch hook that checks the tree invariants after every batch."""
    models = models or scripted_models(site)
    tree = tree or Tree.new(OBJECTIVE, site.root.observation, site.root.url)
    selections: Counter[int] = Counter()

    async def on_batch(report):
        first_new = len(tree) - len(report.new_nodes)
        assert [n.id for n in report.new_nodes] == list(range(first_new, len(tree)))
        assert report.updated_nodes[0].id == report.selected[0] and report.updated_nodes[-1].id == 0
        selections.update(report.selected)
        if check and start == 0:
            check_tree(tree, config, selections)
        return True

    progress = SearchProgress(iterations=start, nodes=len(tree))
    root = tree.root
    result = await search(
        OBJECTIVE,
        root.observation,
        root.url,
        models,
        config,
        cache,
        tree=tree,
        progress=progress,
        on_batch=on_batch,
    )
    return tree, result.stop_reason, result.progress, result.reports


def goal_nodes(tree):
    return [n for n in tree if n.terminal_reason == TerminalReason.GOAL]
