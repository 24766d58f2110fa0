"""The search tree: nodes in an adjacency list, ids sequential per job (root = 0).

Nodes are plain records so that the store can write them as rows and rebuild the tree from rows
(``Tree.from_nodes``) when a job resumes; the children lists are always derived from
``parent_id`` in id order, so a rebuilt tree selects exactly as the original did.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from enum import StrEnum

from common.schemas import HistoryStep


class TerminalReason(StrEnum):
    """Why a node is a leaf that selection never enters."""

    GOAL = "goal"  # its reward value reached value_threshold
    STOP = "stop"  # the action was ``stop [...]``
    MAX_DEPTH = "max_depth"  # it sits at max_depth
    FAILED = "failed"  # its prediction or its score failed; ``reason`` holds the error


@dataclass
class Node:
    """One node. The root has no action, score or reward value.

    ``value`` is the visit-weighted mean of the counted children's values once the node has any,
    else its own ``reward_value`` (0.0 for the root). A new, scored child counts as visited once
    (``visits = 1``); a failed child keeps ``visits = 0`` and never enters a mean.
    """

    id: int
    parent_id: int | None
    depth: int
    action: str | None = None
    reasoning: str = ""
    observation: str = ""
    url: str = ""
    score: int | None = None
    reason: str = ""
    reward_value: float | None = None
    value: float = 0.0
    visits: int = 0
    terminal: bool = False
    terminal_reason: str | None = None
    expanded: bool = False
    unexpandable_reason: str | None = None
    page_cache: str | None = None  # "hit" | "miss" | None, as ``Prediction.page_cache``
    children: list[int] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.terminal_reason == TerminalReason.FAILED

    @property
    def counted(self) -> bool:
        """Whether this node takes part in its parent's weighted mean."""
        return self.visits > 0 and not self.failed

    def to_dict(self) -> dict:
        return asdict(self)


class TreeError(ValueError):
    """Rows that do not form a valid tree (a gap in the ids, a missing parent, a wrong depth)."""


class Tree:
    """All nodes of one search, indexed by id."""

    def __init__(self, objective: str, nodes: dict[int, Node]) -> None:
        self.objective = objective
        self.nodes = nodes

    @classmethod
    def new(cls, objective: str, root_page: str, root_url: str = "") -> Tree:
        return cls(objective, {0: Node(id=0, parent_id=None, depth=0, observation=root_page, url=root_url)})

    @classmethod
    def from_nodes(cls, objective: str, nodes: Iterable[Node], *, sequential: bool = True) -> Tree:
        """Rebuild a tree from stored nodes; children are recomputed from parent ids.

        ``sequential`` demands ids 0..n-1 (a search tree); a pruned tree keeps its original ids
        and so has gaps.
        """
        by_id: dict[int, Node] = {}
        for node in sorted(nodes, key=lambda n: n.id):
            if node.id in by_id:
                raise TreeError(f"duplicate node id {node.id}")
            by_id[node.id] = node
            node.children = []
        if not by_id:
            raise TreeError("a tree needs a root")
        if sequential and list(by_id) != list(range(len(by_id))):
            raise TreeError(f"node ids are not 0..{len(by_id) - 1}")
        roots = [n for n in by_id.values() if n.parent_id is None]
        if len(roots) != 1:
            raise TreeError(f"expected one root, found {len(roots)}")
        for node in by_id.values():
            if node.parent_id is None:
                if node.depth != 0:
                    raise TreeError(f"root {node.id} has depth {node.depth}")
                continue
            parent = by_id.get(node.parent_id)
            if parent is None:
                raise TreeError(f"node {node.id} has unknown parent {node.parent_id}")
            if node.depth != parent.depth + 1:
                raise TreeError(f"node {node.id} has depth {node.depth}, its parent {parent.depth}")
            parent.children.append(node.id)
        return cls(objective, by_id)

    @property
    def root(self) -> Node:
        return next(n for n in self.nodes.values() if n.parent_id is None)

    def __len__(self) -> int:
        return len(self.nodes)

    def __iter__(self) -> Iterator[Node]:
        return iter(self.nodes.values())

    def __getitem__(self, node_id: int) -> Node:
        return self.nodes[node_id]

    def next_id(self) -> int:
        return max(self.nodes) + 1

    def add_child(self, parent_id: int, **fields: object) -> Node:
        parent = self.nodes[parent_id]
        node = Node(id=self.next_id(), parent_id=parent_id, depth=parent.depth + 1, **fields)  # type: ignore[arg-type]
        self.nodes[node.id] = node
        parent.children.append(node.id)
        return node

    def children(self, node_id: int) -> list[Node]:
        return [self.nodes[c] for c in self.nodes[node_id].children]

    def path(self, node_id: int) -> list[Node]:
        """The nodes from the root down to ``node_id``."""
        out = []
        node: Node | None = self.nodes[node_id]
        while node is not None:
            out.append(node)
            node = None if node.parent_id is None else self.nodes[node.parent_id]
        return out[::-1]

    def history(self, node_id: int) -> list[HistoryStep]:
        """The steps that led to ``node_id``: each parent's page, the child's reasoning and action."""
        path = self.path(node_id)
        return [
            HistoryStep(observation=p.observation, url=p.url, reasoning=c.reasoning, action=c.action or "")
            for p, c in itertools.pairwise(path)
        ]

    def url_history(self, node_id: int) -> list[str]:
        """The URLs of the pages before ``node_id``, oldest first."""
        return [n.url for n in self.path(node_id)[:-1]]

    def best_value(self) -> float:
        values = [n.reward_value for n in self.nodes.values() if n.reward_value is not None]
        return max(values, default=0.0)

    def to_dict(self) -> dict:
        return {"objective": self.objective, "nodes": [n.to_dict() for n in self.nodes.values()]}

    @classmethod
    def from_dict(cls, data: dict, *, sequential: bool = True) -> Tree:
        nodes = [Node(**{k: v for k, v in row.items() if k != "children"}) for row in data["nodes"]]
        return cls.from_nodes(data["objective"], nodes, sequential=sequential)
