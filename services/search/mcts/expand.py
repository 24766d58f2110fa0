"""Expansion of a batch of picked leaves, in stages, and only then the tree changes.

The stages run over every pick of the batch at once, so each model service sees the batch's
requests together (a vLLM server batches them): all policy calls, then the pages (cache lookups
and world-model calls, ``pages.py``), then the page cache in pick order (so which branch's page
wins a URL does not depend on timing), then all reward calls. ``expand`` returns what the
models said (``Expansion``s) without touching the tree; ``apply`` adds one node's children. A
``ModelOutage`` or ``ModelRefused`` from any call leaves the batch unapplied, so the tree is
exactly as before it.

Per node: the node's seed (``Pick.seed``) goes to the policy; child ``j`` is predicted and scored
with ``child_seed(seed, j)``. Candidates are parsed, made canonical and de-duplicated in order;
``stop [...]`` is not sent to the world model (its child shows the parent's page). Nothing a model
does on one item crashes the search: a failure lands on the node it concerns, with a reason.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from common.actions import ActionParseError, parse_action
from common.schemas import Candidate, HistoryStep, Usage
from services.search.mcts.config import MCTSConfig
from services.search.mcts.interfaces import (
    ModelOutage,
    ModelRefused,
    Models,
    NodeState,
    PageCache,
    Prediction,
    Proposal,
    Score,
    ScoreInput,
)
from services.search.mcts.pages import predict_pages, through_cache
from services.search.mcts.select import Pick
from services.search.mcts.tree import Node, TerminalReason, Tree
from services.seeds import child_seed

Outcome = Prediction | Score | Exception


@dataclass
class Expansion:
    """What the models said about one picked leaf; ``apply`` puts it into the tree."""

    node_id: int
    usage: Usage = field(default_factory=Usage)
    children: list[dict[str, Any]] = field(default_factory=list)  # the new children's fields, in order
    unexpandable_reason: str | None = None  # set when there are no children to add
    cache_hits: int = 0
    cache_misses: int = 0
    cache_saved: int = 0  # world-model calls (or their page halves) the cache made unnecessary
    notes: list[str] = field(default_factory=list)


@dataclass
class _Plan:
    """One pick's way through the stages."""

    pick: Pick
    state: NodeState
    candidates: list[Candidate] = field(default_factory=list)
    predictions: list[Prediction | Exception] = field(default_factory=list)
    scores: list[Score | Exception] = field(default_factory=list)
    usages: list[Usage] = field(default_factory=list)
    failures: list[Exception] = field(default_factory=list)  # each failure's tokens count once
    result: Expansion = field(init=False)

    def __post_init__(self) -> None:
        self.result = Expansion(node_id=self.pick.node.id)

    def fail(self, reason: str, usage: Usage | None = None) -> None:
        self.result.unexpandable_reason = reason
        if usage is not None:
            self.usages.append(usage)


async def expand(
    tree: Tree,
    picks: list[Pick],
    config: MCTSConfig,
    models: Models,
    cache: PageCache | None,
    on_phase: Callable[[str, str], None] | None = None,
) -> list[Expansion]:
    """The batch's expansions, in pick order; the tree is not changed. ``on_phase(name, detail)``
    hears each stage as it starts (``proposing``, ``predicting``, ``scoring``)."""
    phase = on_phase or (lambda name, detail: None)
    plans = [_Plan(p, node_state(tree, p.node, p.seed, config.k)) for p in picks]
    phase("proposing", _count(len(plans), "leaf", "leaves") + _depths(plans))
    await _all(_propose(models, plan) for plan in plans)
    live = [plan for plan in plans if plan.candidates]
    if live:
        phase("predicting", _count(sum(len(p.candidates) for p in live), "page", "pages"))
    await _all(predict_pages(models, cache, plan) for plan in live)
    await through_cache(cache, live)  # in pick order: the first page for a URL wins, whatever the timing
    pages = sum(isinstance(pred, Prediction) for plan in live for pred in plan.predictions)
    if pages:
        phase("scoring", _count(pages, "child", "children"))
    await _all(_score(models, tree.objective, plan) for plan in live)
    for plan in live:
        _children(plan, config)
    for plan in plans:
        plan.result.usage = sum(plan.usages, Usage())
    return [plan.result for plan in plans]


def apply(tree: Tree, expansion: Expansion) -> list[Node]:
    """Add one expansion's children to the tree (or mark its node unexpandable); the new nodes."""
    node = tree[expansion.node_id]
    if not expansion.children:
        node.unexpandable_reason = expansion.unexpandable_reason
        return []
    new = [tree.add_child(node.id, **fields) for fields in expansion.children]
    node.expanded = True
    if not any(c.counted for c in new):
        node.unexpandable_reason = f"every child failed ({new[0].reason})"
    return new


async def _all(calls: Iterable[Awaitable[None]]) -> None:
    """Run the stage's calls together; a refusal, else an outage, of any of them is raised."""
    outcomes = await asyncio.gather(*calls, return_exceptions=True)
    for kind in (ModelRefused, ModelOutage, BaseException):
        for outcome in outcomes:
            if isinstance(outcome, kind):
                raise outcome


# --- the stages -----------------------------------------------------------------------------------


async def _propose(models: Models, plan: _Plan) -> None:
    try:
        proposal = await models.proposer.propose(plan.state)
    except (ModelOutage, ModelRefused):
        raise
    except Exception as exc:
        plan.fail(f"policy failed: {_describe(exc)}", _usage_of(exc))
        return
    if not isinstance(proposal, Proposal):
        plan.fail(f"policy failed: returned {type(proposal).__name__}, not a Proposal")
        return
    plan.usages.append(proposal.usage)
    candidates, dropped = distinct_candidates(list(proposal.candidates or []))
    if not candidates:
        why = proposal.error or (f"{dropped} malformed" if dropped else "the policy returned none")
        plan.fail(f"no valid candidates ({why})")
    plan.candidates = candidates


async def _score(models: Models, objective: str, plan: _Plan) -> None:
    node, seed = plan.pick.node, plan.pick.seed
    items = [
        ScoreInput(
            [*plan.state.history, HistoryStep(observation=node.observation, url=node.url,
                                              reasoning=cand.reasoning, action=cand.action)],
            pred.observation,
            pred.url,
            child_seed(seed, j),
            parent_id=node.id,
        )
        for j, (cand, pred) in enumerate(zip(plan.candidates, plan.predictions, strict=True))
        if isinstance(pred, Prediction)
    ]  # fmt: skip
    if not items:
        return
    try:
        scores = list(await models.scorer.score(objective, items))
    except (ModelOutage, ModelRefused):
        raise
    except Exception as exc:
        plan.usages.append(_usage_of(exc))
        plan.scores = [exc] * len(items)
        return
    if len(scores) != len(items):
        err = ValueError(f"reward model returned {len(scores)} results for {len(items)} items")
        plan.scores = [err] * len(items)
        return
    for s in scores:
        if isinstance(s, Exception):
            plan.usages.append(_usage_of(s))  # per-item failures are distinct objects
        elif not isinstance(s, Score):
            s = TypeError(f"reward model returned {type(s).__name__}, not a Score")
        else:
            plan.usages.append(s.usage)
            if not (isinstance(s.value, int | float) and math.isfinite(s.value) and 0.0 <= s.value <= 1.0):
                s = ValueError(f"reward value {s.value!r} is outside [0, 1]")
        plan.scores.append(s)


def _children(plan: _Plan, config: MCTSConfig) -> None:
    """The children's fields: scored ones with their value, failed ones as failed leaves."""
    depth = plan.pick.node.depth + 1
    scores = iter(plan.scores)
    for cand, pred in zip(plan.candidates, plan.predictions, strict=True):
        fields: dict[str, Any] = {"action": cand.action, "reasoning": cand.reasoning}
        outcome: Outcome = pred if isinstance(pred, Exception) else next(scores)
        if isinstance(pred, Prediction):
            fields.update(observation=pred.observation, url=pred.url, page_cache=pred.page_cache)
        if isinstance(outcome, Exception):
            role = "world model" if outcome is pred else "reward model"
            reason = f"{role} failed: {_describe(outcome)}"
            fields.update(terminal=True, terminal_reason=TerminalReason.FAILED.value, reason=reason)
        else:
            value = float(outcome.value)
            leaf = _terminal_reason(value, cand.action, depth, config)
            fields.update(
                score=outcome.score,
                reason=outcome.reason,
                reward_value=value,
                value=value,
                visits=1,
                terminal=leaf is not None,
                terminal_reason=leaf,
            )
        plan.result.children.append(fields)


# --- helpers --------------------------------------------------------------------------------------


def node_state(tree: Tree, node: Node, seed: int | None, k: int) -> NodeState:
    return NodeState(
        objective=tree.objective,
        observation=node.observation,
        url=node.url,
        history=tree.history(node.id),
        url_history=tree.url_history(node.id),
        node_id=node.id,
        depth=node.depth,
        k=k,
        seed=seed,
    )


def distinct_candidates(candidates: list[Candidate]) -> tuple[list[Candidate], int]:
    """Candidates with a parseable action, first of each canonical action; and how many were dropped."""
    seen: set[str] = set()
    kept: list[Candidate] = []
    for cand in candidates:
        if not isinstance(cand, Candidate):
            continue
        try:
            canonical = str(parse_action(cand.action))
        except ActionParseError:
            continue
        if canonical in seen:
            continue
        seen.add(canonical)
        kept.append(cand.model_copy(update={"action": canonical}))
    return kept, len(candidates) - len(kept)


def _terminal_reason(value: float, action: str, depth: int, config: MCTSConfig) -> str | None:
    if value >= config.value_threshold:
        return TerminalReason.GOAL.value
    if _is_stop(action):
        return TerminalReason.STOP.value
    if depth >= config.max_depth:
        return TerminalReason.MAX_DEPTH.value
    return None


def _is_stop(action: str) -> bool:
    return parse_action(action).is_stop


def _count(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


def _depths(plans: list[_Plan]) -> str:
    depths = sorted({plan.pick.node.depth for plan in plans})
    return f" at depth {', '.join(map(str, depths))}"


def _usage_of(exc: BaseException) -> Usage:
    usage = getattr(exc, "usage", None)
    return usage if isinstance(usage, Usage) else Usage()


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
