"""Selection: up to W leaves per batch, by UCB with WU-UCT's count of visits still in flight.

From the root, among children whose subtree is still open, the not yet expanded ones go first;
the highest ``U = v_C + c * sqrt(ln N_P / N_C)`` wins and ties fall to the selection's generator.
A subtree is closed when its node is terminal, unexpandable, or all its children are closed.

With W leaves in flight (a batch), a leaf already picked is closed for the rest of the batch (its
expansion is pending), and every pick counts as a visit of each node on its path before its
result is known: ``N`` above is ``visits + in_flight`` (WU-UCT, Liu et al. 2020, "unobserved
samples"). Values are left alone, unlike the plain virtual loss, which would score the path as a
loss meanwhile: our values are LLM judgements in [0, 1], so a virtual loss would push later picks
off good branches for a reason that is not evidence. With W = 1 nothing is in flight and this is
plain UCT.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from dataclasses import dataclass, field

from services.search.mcts.budget import StopReason
from services.search.mcts.config import MCTSConfig
from services.search.mcts.tree import Node, TerminalReason, Tree
from services.seeds import iteration_rng, node_seed

_TIE = 1e-12  # UCB scores this close are a tie, broken by the selection's generator


@dataclass
class InFlight:
    """The picks of the current batch: their leaves, and the visits they add along their paths."""

    leaves: set[int] = field(default_factory=set)
    visits: Counter[int] = field(default_factory=Counter)

    def add(self, tree: Tree, leaf: Node) -> None:
        self.leaves.add(leaf.id)
        for node in tree.path(leaf.id):
            self.visits[node.id] += 1


@dataclass
class Pick:
    """One selected leaf, its generator (already past the tie-breaks) and its node seed."""

    node: Node
    rng: random.Random
    seed: int


def open_nodes(tree: Tree, closed: set[int] = frozenset()) -> set[int]:  # type: ignore[assignment]
    """Ids of the nodes whose subtree still holds something to expand (``closed``: picked leaves)."""
    open_: set[int] = set()
    for node in sorted(tree, key=lambda n: n.id, reverse=True):  # children have larger ids
        if node.terminal or node.unexpandable_reason is not None or node.id in closed:
            continue
        if not node.expanded or any(c in open_ for c in node.children):
            open_.add(node.id)
    return open_


def ucb(value: float, parent_visits: int, visits: int, exploration: float) -> float:
    """U = v_C + c * sqrt(ln n_P / n_C); a new child counts as visited once, so n_C >= 1."""
    return value + exploration * math.sqrt(math.log(max(parent_visits, 1)) / max(visits, 1))


def select(
    tree: Tree, config: MCTSConfig, rng: random.Random, in_flight: InFlight | None = None
) -> Node | None:
    """Descend from the root to an unexpanded leaf not yet in flight; None when there is none."""
    pending = in_flight or InFlight()
    open_ = open_nodes(tree, pending.leaves)
    node = tree.root
    if node.id not in open_:
        return None
    while node.expanded:
        kids = [c for c in tree.children(node.id) if c.id in open_]
        pool = [c for c in kids if not c.expanded] or kids
        parent_visits = node.visits + pending.visits[node.id]
        scores = [
            ucb(c.value, parent_visits, c.visits + pending.visits[c.id], config.exploration) for c in pool
        ]
        best = max(scores)
        ties = [c for c, s in zip(pool, scores, strict=True) if s >= best - _TIE]
        node = ties[0] if len(ties) == 1 else rng.choice(ties)
    return node


def select_batch(tree: Tree, config: MCTSConfig, iteration: int, width: int) -> list[Pick]:
    """Up to ``width`` leaves; pick ``i`` is the job's selection ``iteration + i`` (its generator)."""
    in_flight = InFlight()
    picks: list[Pick] = []
    for i in range(width):
        rng = iteration_rng(config.seed, iteration + i)
        node = select(tree, config, rng, in_flight)
        if node is None:
            break
        in_flight.add(tree, node)
        picks.append(Pick(node, rng, node_seed(rng)))
    return picks


def exhausted_reason(tree: Tree) -> StopReason:
    """MAX_DEPTH when a depth-limited leaf exists (a deeper limit would go on), else EXHAUSTED."""
    if any(n.terminal_reason == TerminalReason.MAX_DEPTH for n in tree):
        return StopReason.MAX_DEPTH
    return StopReason.EXHAUSTED
