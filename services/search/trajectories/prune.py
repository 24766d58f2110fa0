"""Pruning (paper section 3.3): merge redundant nodes before trajectories are extracted.

Two kinds of redundancy are merged, top-down from the root:
- a child that repeats its parent's action is removed and its children move up to the parent;
- among siblings, a node redundant with an earlier kept sibling is removed and its children move
  under the kept one (which then has its own children compared again, recursively).
The kept node of a sibling pair is the more valuable one (then the more visited, then the older),
so merging never drops a goal page. The search tree itself is left untouched: pruning works on a
copy that keeps the original node ids (so node paths still point at stored rows) and whose
parent links and depths are consistent again afterwards. Failed children take no part.

A moved child's action was proposed on the removed node's page, and a world model numbers the
elements of each page it predicts afresh, so on the kept node's page the same id may name
another element or none. Each moved action that names an element is re-pointed at the element
with the same content on the kept page (``diff_observations``' id mapping), in the action and in
the reasoning's ``[id]`` mentions; when some element has no counterpart there, the two nodes are
not merged (a training sample must never click what its page does not show).
"""

from __future__ import annotations

import copy
import dataclasses
import re
from dataclasses import dataclass, field

from common.actions import Action, ActionParseError, parse_action
from common.observation import diff_observations, parse_observation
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


def _view(node: Node, tree: Tree) -> ActionView:
    parent = tree.nodes.get(node.parent_id) if node.parent_id is not None else None
    return ActionView(
        action=node.action or "",
        observation=node.observation,
        url=node.url,
        page=parent.observation if parent else "",
        page_url=parent.url if parent else "",
    )


def _rank(node: Node) -> tuple[float, int, int]:
    return (node.value, node.visits, -node.id)


Regrounding = dict[int, tuple[str, str]]  # child id -> (action, reasoning) on the kept page


def element_of(action: str | None, page: str) -> tuple[str, str] | None:
    """(role, name) of the element ``action`` names on ``page``; None when it names none there."""
    try:
        element_id = parse_action(action or "").element_id
    except ActionParseError:
        return None
    if element_id is None:
        return None
    found = next((e for e in parse_observation(page).elements if e.id == element_id), None)
    return None if found is None else (found.role, found.name)


_ID_MENTION = re.compile(r"\[(\d+)\]")


def reground(children: list[Node], old_page: str, new_page: str) -> Regrounding | None:
    """The moved children's actions and reasonings re-pointed from ``old_page``'s element ids to
    ``new_page``'s; None when a scored child acts on an element ``new_page`` does not show."""
    if old_page == new_page or not children:
        return {}
    old, new = parse_observation(old_page), parse_observation(new_page)
    on_old_page = {e.id for e in old.elements}
    diff = diff_observations(old, new)
    mapping = {
        a.id: b.id for a, b in (*diff.unchanged, *diff.changed) if (a.role, a.name) == (b.role, b.name)
    }

    def mention(m: re.Match[str]) -> str:
        return f"[{mapping.get(m.group(1), m.group(1))}]"

    out: Regrounding = {}
    for child in children:
        action_text = child.action or ""
        try:
            action: Action | None = parse_action(action_text)
        except ActionParseError:
            action = None
        if action is not None and action.element_id in on_old_page:
            new_id = mapping.get(action.element_id)
            if new_id is None:
                if child.failed:
                    continue
                return None
            action_text = str(dataclasses.replace(action, element_id=new_id))
        reasoning = _ID_MENTION.sub(mention, child.reasoning)
        if (action_text, reasoning) != (child.action or "", child.reasoning):
            out[child.id] = (action_text, reasoning)
    return out


class _Pruner:
    def __init__(self, tree: Tree, comparer: Comparer) -> None:
        self.tree = tree
        self.comparer = comparer
        self.merged: dict[int, int] = {}

    def _regrounding(self, new_parent: Node, loser: Node) -> Regrounding | None:
        return reground(self.tree.children(loser.id), loser.observation, new_parent.observation)

    def _adopt(self, new_parent: Node, loser: Node, regrounding: Regrounding) -> None:
        """Move ``loser``'s children under ``new_parent`` (actions re-pointed) and drop ``loser``."""
        parent = self.tree[loser.parent_id]  # type: ignore[index]
        parent.children.remove(loser.id)
        for cid in loser.children:
            child = self.tree[cid]
            if cid in regrounding:
                child.action, child.reasoning = regrounding[cid]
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

    def _same_element(self, node: Node, child: Node) -> bool:
        """Whether ``child``'s action names the element ``node``'s did (ids are per page: ``[12]``
        on ``node``'s page may be another element than ``[12]`` on the page before it)."""
        before = self.tree[node.parent_id].observation  # type: ignore[index]
        first, second = element_of(node.action, before), element_of(child.action, node.observation)
        return first is None or second is None or first == second

    async def _repeats_parent(self, node: Node) -> bool:
        """Merge children that repeat ``node``'s own action into it; True when something moved."""
        if node.action is None:
            return False
        for cid in list(node.children):
            child = self.tree[cid]
            if (
                not child.failed
                and child.action
                and self._same_element(node, child)
                and await self.comparer.redundant(_view(node, self.tree), _view(child, self.tree))
            ):
                regrounding = self._regrounding(node, child)
                if regrounding is not None:
                    self._adopt(node, child, regrounding)
                    return True
        return False

    async def _merge_siblings(self, node: Node) -> bool:
        kept: list[Node] = []
        for cid in list(node.children):
            child = self.tree[cid]
            if child.failed or not child.action:
                continue
            for other in kept:
                if await self.comparer.redundant(_view(other, self.tree), _view(child, self.tree)):
                    winner, loser = (other, child) if _rank(other) >= _rank(child) else (child, other)
                    regrounding = self._regrounding(winner, loser)
                    if regrounding is not None:
                        self._adopt(winner, loser, regrounding)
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
