"""Pruning (paper section 3.3): merge redundant nodes before trajectories are extracted.

Two kinds of redundancy are merged, top-down from the root:
- a child that repeats its parent's action is removed and its children move up to the parent;
- among siblings, a node redundant with an earlier kept sibling is removed and its children move
  under the kept one (which then has its own children compared again, recursively).
The kept node of a sibling pair is the more valuable one (then the more visited, then the older),
so merging never drops a goal page. The search tree itself is left untouched: pruning works on a
copy that keeps the original node ids (so node paths still point at stored rows) and whose
parent links and depths are consistent again afterwards. Failed children take no part.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from services.search.mcts.tree import Node, Tree
from services.search.trajectories.compare import ActionView, Comparer, TextSimilarityComparer


@dataclass
class PruneResult:
    tree: Tree
    merged: dict[int, int] = field(default_factory=dict)  # removed node id -> the node it went into

    def resolve(self, node_id: int) -> int:
        """The id that stands for ``node_id`` in the pruned tree (itself if it was kept)."""
        while node_id in self.merged:
            node_id = self.merged[node_id]
        return node_id


def _view(node: Node) -> ActionView:
    return ActionView(action=node.action or "", observation=node.observation, url=node.url)


def _rank(node: Node) -> tuple[float, int, int]:
    return (node.value, node.visits, -node.id)


class _Pruner:
    def __init__(self, tree: Tree, comparer: Comparer) -> None:
        self.tree = tree
        self.comparer = comparer
        self.merged: dict[int, int] = {}

    def _adopt(self, new_parent: Node, loser: Node) -> None:
        """Move ``loser``'s children under ``new_parent`` and drop ``loser``."""
        parent = self.tree[loser.parent_id]  # type: ignore[index]
        parent.children.remove(loser.id)
        for cid in loser.children:
            child = self.tree[cid]
            child.parent_id = new_parent.id
            self._shift(child, new_parent.depth + 1 - child.depth)
            new_parent.children.append(cid)
        new_parent.children.sort()
        del self.tree.nodes[loser.id]
        self.merged[loser.id] = new_parent.id

    def _shift(self, node: Node, delta: int) -> None:
        if delta == 0:
            return
        stack = [node]
        while stack:
            n = stack.pop()
            n.depth += delta
            stack.extend(self.tree[c] for c in n.children)

    async def _repeats_parent(self, node: Node) -> bool:
        """Merge children that repeat ``node``'s own action into it; True when something moved."""
        if node.action is None:
            return False
        for cid in list(node.children):
            child = self.tree[cid]
            if not child.failed and child.action and await self.comparer.redundant(_view(node), _view(child)):
                self._adopt(node, child)
                return True
        return False

    async def _merge_siblings(self, node: Node) -> bool:
        kept: list[Node] = []
        for cid in list(node.children):
            child = self.tree[cid]
            if child.failed or not child.action:
                continue
            for other in kept:
                if await self.comparer.redundant(_view(other), _view(child)):
                    winner, loser = (other, child) if _rank(other) >= _rank(child) else (child, other)
                    self._adopt(winner, loser)
                    return True
            kept.append(child)
        return False

    async def run(self) -> None:
        queue = [self.tree.root]
        while queue:
            node = queue.pop(0)
            while await self._repeats_parent(node) or await self._merge_siblings(node):
                pass
            queue.extend(self.tree[c] for c in node.children)


async def prune(tree: Tree, comparer: Comparer | None = None) -> PruneResult:
    """A pruned copy of ``tree``; ``merged`` records where every removed node went."""
    work = Tree(tree.objective, copy.deepcopy(tree.nodes))
    pruner = _Pruner(work, comparer or TextSimilarityComparer())
    await pruner.run()
    return PruneResult(tree=work, merged=pruner.merged)
