"""WebMCTS (paper section 3.2): the one search loop, a batch of W leaves at a time.

A batch = ``select_batch`` up to W leaves (``select.py``), ``expand`` them together
(``expand.py``: the model calls, nothing applied yet), then, in selection order, ``apply`` each
expansion and ``backpropagate`` from its node. Everything random draws from the selections' own
generators (``services.seeds``), so for a given seed and W a job rebuilt from the database
replays exactly, and W = 1 is the classic one-leaf-per-iteration search.

``search`` is the only loop. The worker drives it through ``on_batch`` (it commits each batch
there) and ``on_phase`` (it shows the job's phase: ``proposing``, ``predicting``, ``scoring``,
``committing``, each with what it is about) and adds nothing else; tests drive it the same way.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from common.schemas import Usage
from services.search.mcts.budget import SearchProgress, StopReason, check_budget
from services.search.mcts.config import MCTSConfig
from services.search.mcts.expand import apply, expand
from services.search.mcts.interfaces import Models, PageCache
from services.search.mcts.select import exhausted_reason, select_batch
from services.search.mcts.tree import Node, TerminalReason, Tree


@dataclass
class BatchReport:
    """What one batch changed: the store writes ``new_nodes`` and ``updated_nodes`` together."""

    iteration: int  # the job's selections before this batch
    selected: list[int]  # the picked leaves, in selection order; empty: nothing left to expand
    new_nodes: list[Node] = field(default_factory=list)
    updated_nodes: list[Node] = field(default_factory=list)  # the picked nodes and their ancestors
    usage: Usage = field(default_factory=Usage)
    cache_hits: int = 0
    cache_misses: int = 0
    cache_saved: int = 0  # world-model calls (or their page halves) the cache made unnecessary
    notes: list[str] = field(default_factory=list)  # what the predictor had to work around
    goals: int = 0  # new goal leaves
    expanded: int = 0  # picked nodes that got children
    stop: StopReason | None = None  # EXHAUSTED or MAX_DEPTH when nothing was selected


@dataclass
class SearchResult:
    tree: Tree
    stop_reason: StopReason
    progress: SearchProgress
    reports: list[BatchReport]


OnBatch = Callable[[BatchReport], Awaitable[bool]]
OnPhase = Callable[[str, str], None]  # (phase, what it is about), e.g. ("predicting", "3 pages")


def _no_phase(name: str, detail: str) -> None:
    return None


async def search(
    objective: str,
    root_page: str,
    root_url: str,
    models: Models,
    config: MCTSConfig,
    cache: PageCache | None,
    *,
    tree: Tree | None = None,
    progress: SearchProgress | None = None,
    on_batch: OnBatch | None = None,
    on_phase: OnPhase | None = None,
) -> SearchResult:
    """Search the task until a stop reason, from a new tree or from ``tree`` (a resumed one of the
    task) with its ``progress`` so far.

    ``on_batch(report)`` runs after each batch; it answers whether to go on (False: cancelled).
    A ``ModelOutage`` or ``ModelRefused`` propagates with the tree as it was before that batch.
    """
    tree = tree or Tree.new(objective, root_page, root_url)
    progress = progress or SearchProgress(nodes=len(tree))
    phase = on_phase or _no_phase
    base, started = progress.elapsed_s, time.monotonic()
    reports: list[BatchReport] = []
    while True:
        progress.elapsed_s = base + time.monotonic() - started
        if (stop := check_budget(progress, config)) is not None:
            break
        width = min(config.parallel, config.iterations - progress.iterations)
        report = await run_batch(tree, config, models, cache, progress.iterations, width, phase)
        if not report.selected:
            stop = report.stop or StopReason.EXHAUSTED
            break
        record(progress, report, tree)
        progress.elapsed_s = base + time.monotonic() - started  # what a commit of the batch stores
        reports.append(report)
        phase("committing", f"iterations {report.iteration + 1}-{progress.iterations}")
        if on_batch is not None and not await on_batch(report):
            stop = StopReason.CANCELLED
            break
    return SearchResult(tree=tree, stop_reason=stop, progress=progress, reports=reports)


async def run_batch(
    tree: Tree,
    config: MCTSConfig,
    models: Models,
    cache: PageCache | None,
    iteration: int,
    width: int,
    on_phase: OnPhase = _no_phase,
) -> BatchReport:
    """One batch of up to ``width`` leaves, starting at the job's selection ``iteration``."""
    picks = select_batch(tree, config, iteration, width)
    if not picks:
        return BatchReport(iteration=iteration, selected=[], stop=exhausted_reason(tree))
    expansions = await expand(tree, picks, config, models, cache, on_phase)
    report = BatchReport(iteration=iteration, selected=[p.node.id for p in picks])
    updated: dict[int, Node] = {}
    for expansion in expansions:
        new = apply(tree, expansion)
        updated.update((n.id, n) for n in backpropagate(tree, expansion.node_id))
        report.new_nodes += new
        report.expanded += bool(new)
        report.usage = report.usage + expansion.usage
        report.cache_hits += expansion.cache_hits
        report.cache_misses += expansion.cache_misses
        report.cache_saved += expansion.cache_saved
        report.notes += [n for n in expansion.notes if n not in report.notes]
    report.updated_nodes = list(updated.values())
    report.goals = sum(1 for n in report.new_nodes if n.terminal_reason == TerminalReason.GOAL)
    return report


def backpropagate(tree: Tree, node_id: int) -> list[Node]:
    """n += 1 and v = sum(n_i v_i) / sum(n_i) over the counted children, from node_id up to the root.

    A node without counted children keeps its own reward value (the root: 0.0), so no mean ever
    divides by zero. Returns the nodes it changed, the selected node first.
    """
    changed: list[Node] = []
    current: Node | None = tree[node_id]
    while current is not None:
        current.visits += 1
        counted = [c for c in tree.children(current.id) if c.counted]
        if counted:
            current.value = sum(c.visits * c.value for c in counted) / sum(c.visits for c in counted)
        else:
            current.value = current.reward_value or 0.0
        changed.append(current)
        current = None if current.parent_id is None else tree[current.parent_id]
    return changed


def record(progress: SearchProgress, report: BatchReport, tree: Tree) -> None:
    """Fold one batch into the running totals (the worker keeps the same totals in the job row)."""
    progress.iterations = report.iteration + len(report.selected)
    progress.nodes = len(tree)
    progress.usage = progress.usage + report.usage
    progress.goals += report.goals
    progress.best_value = tree.best_value()
    progress.cache_hits += report.cache_hits
    progress.cache_misses += report.cache_misses
    progress.cache_saved += report.cache_saved
