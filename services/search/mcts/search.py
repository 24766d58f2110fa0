"""WebMCTS (paper section 3.2) as a few functions over a ``Tree`` and the ``Models`` interfaces.

One iteration = ``select`` a node by UCB, ``expand`` it (one policy call, one batched world-model
call, one batched reward call), ``backpropagate`` from it to the root. Everything random draws
from the iteration's own generator, so a job rebuilt from the database replays exactly.
Nothing a model does crashes the search: a failure lands on the node it concerns, with a reason.
"""

from __future__ import annotations

import inspect
import math
import random
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from common.actions import ActionParseError, parse_action
from common.cache import normalise_url
from common.schemas import Candidate, HistoryStep, Usage
from services.search.mcts.budget import SearchProgress, StopReason, check_budget
from services.search.mcts.config import MCTSConfig
from services.search.mcts.interfaces import (
    Models,
    NodeState,
    PageCache,
    Prediction,
    Proposal,
    Score,
    ScoreInput,
)
from services.search.mcts.tree import Node, TerminalReason, Tree
from services.seeds import child_seed, iteration_rng, node_seed

_TIE = 1e-12  # UCB scores this close are a tie, broken by the iteration's generator


@dataclass
class IterationReport:
    """What one iteration changed: the store writes ``new_nodes`` and ``updated_nodes`` together."""

    iteration: int
    selected: int | None  # None: nothing left to expand; the tree is unchanged
    new_nodes: list[Node] = field(default_factory=list)
    updated_nodes: list[Node] = field(default_factory=list)  # the selected node and its ancestors
    usage: Usage = field(default_factory=Usage)
    cache_hits: int = 0
    cache_misses: int = 0
    goals: int = 0  # new goal leaves
    stop: StopReason | None = None  # EXHAUSTED or MAX_DEPTH when selected is None


@dataclass
class SearchResult:
    tree: Tree
    stop_reason: StopReason
    progress: SearchProgress
    reports: list[IterationReport]


def record(progress: SearchProgress, report: IterationReport, tree: Tree) -> None:
    """Fold one iteration into the running totals (the runner does the same into the job row)."""
    if report.selected is None:
        progress.tree_stop = report.stop
        return
    progress.iterations = report.iteration + 1
    progress.nodes = len(tree)
    progress.usage = progress.usage + report.usage
    progress.goals += report.goals
    progress.best_value = tree.best_value()
    progress.cache_hits += report.cache_hits
    progress.cache_misses += report.cache_misses


# --- selection -----------------------------------------------------------------------------------


def open_nodes(tree: Tree) -> set[int]:
    """Ids of the nodes whose subtree still holds something to expand."""
    open_: set[int] = set()
    for node in sorted(tree, key=lambda n: n.id, reverse=True):  # children have larger ids
        if node.terminal or node.unexpandable_reason is not None:
            continue
        if not node.expanded or any(c in open_ for c in node.children):
            open_.add(node.id)
    return open_


def ucb(child: Node, parent_visits: int, exploration: float) -> float:
    """U = v_C + c * sqrt(ln n_P / n_C); a new child counts as visited once, so n_C >= 1."""
    return child.value + exploration * math.sqrt(math.log(max(parent_visits, 1)) / max(child.visits, 1))


def select(tree: Tree, config: MCTSConfig, rng: random.Random) -> Node | None:
    """Descend from the root to an unexpanded node; None when the whole tree is exhausted.

    At each level the not-yet-expanded children go first; among the candidates the highest UCB
    wins and ties are broken by ``rng``. Closed subtrees (terminal, unexpandable, exhausted) are
    never entered.
    """
    open_ = open_nodes(tree)
    node = tree.root
    if node.id not in open_:
        return None
    while node.expanded:
        kids = [c for c in tree.children(node.id) if c.id in open_]
        pool = [c for c in kids if not c.expanded] or kids
        scores = [ucb(c, node.visits, config.exploration) for c in pool]
        best = max(scores)
        ties = [c for c, s in zip(pool, scores, strict=True) if s >= best - _TIE]
        node = ties[0] if len(ties) == 1 else rng.choice(ties)
    return node


def exhausted_reason(tree: Tree) -> StopReason:
    """MAX_DEPTH when a depth-limited leaf exists (a deeper limit would go on), else EXHAUSTED."""
    if any(n.terminal_reason == TerminalReason.MAX_DEPTH for n in tree):
        return StopReason.MAX_DEPTH
    return StopReason.EXHAUSTED


# --- expansion -----------------------------------------------------------------------------------


@dataclass
class Expansion:
    new_nodes: list[Node] = field(default_factory=list)
    usage: Usage = field(default_factory=Usage)
    cache_hits: int = 0
    cache_misses: int = 0


def _usage_of(exc: BaseException) -> Usage:
    usage = getattr(exc, "usage", None)
    return usage if isinstance(usage, Usage) else Usage()


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def node_state(tree: Tree, node: Node, config: MCTSConfig, seed: int | None) -> NodeState:
    return NodeState(
        objective=tree.objective,
        observation=node.observation,
        url=node.url,
        history=tree.history(node.id),
        url_history=tree.url_history(node.id),
        node_id=node.id,
        depth=node.depth,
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


def _is_stop(action: str) -> bool:
    return parse_action(action).is_stop


async def _predict(models: Models, state: NodeState, node: Node, cands: list[Candidate], usage: list[Usage]):
    """One result per candidate. ``stop`` ends the episode on the current page: no model call."""
    to_predict = [c.action for c in cands if not _is_stop(c.action)]
    predicted: list[Prediction | Exception] = []
    if to_predict:
        try:
            predicted = list(await models.predictor.predict(state, to_predict))
        except Exception as exc:
            predicted = [exc] * len(to_predict)
        if len(predicted) != len(to_predict):
            err = ValueError(f"world model returned {len(predicted)} results for {len(to_predict)} actions")
            predicted = [err] * len(to_predict)
    it = iter(predicted)
    out: list[Prediction | Exception] = []
    seen: set[int] = set()  # one exception for the whole batch is accounted once
    for cand in cands:
        if _is_stop(cand.action):
            out.append(Prediction(observation=node.observation, url=node.url))
            continue
        result = next(it)
        if isinstance(result, Exception):
            if id(result) not in seen:
                seen.add(id(result))
                usage.append(_usage_of(result))
        elif isinstance(result, Prediction):
            usage.append(result.usage)
            if not result.observation.strip():
                result = ValueError("world model returned an empty page")
        else:
            result = TypeError(f"world model returned {type(result).__name__}, not a Prediction")
        out.append(result)
    return out


def _same_page_url(a: str, b: str) -> bool:
    try:
        return normalise_url(a) == normalise_url(b)
    except ValueError:
        return a == b


async def _through_cache(
    cache: PageCache | None,
    node: Node,
    cands: list[Candidate],
    preds: list[Prediction | Exception],
    exp: Expansion,
) -> list[Prediction | Exception]:
    """The first page generated for a URL wins; every later branch reaching that URL sees it.

    A prediction that stays on the node's own URL (a tab switch, an opened menu, typed text, or a
    world-model URL derived as ``<url>#ws-...``) changed the page in place: the URL does not
    identify that state, so the cache is not consulted for it. Otherwise the cached parent page
    would overwrite the action's effect.
    """
    if cache is None:
        return preds
    out: list[Prediction | Exception] = []
    for cand, pred in zip(cands, preds, strict=True):
        if (
            isinstance(pred, Exception)
            or not pred.url
            or _is_stop(cand.action)
            or _same_page_url(pred.url, node.url)
        ):
            out.append(pred)
            continue
        try:
            page, hit = await cache.get_or_set(pred.url, pred.observation)
        except Exception:  # a broken cache degrades to no cache, never to a failed expansion
            page, hit = pred.observation, False
        if not isinstance(page, str) or not page.strip():
            page, hit = pred.observation, False
        if hit:
            exp.cache_hits += 1
        else:
            exp.cache_misses += 1
        out.append(Prediction(observation=page, url=pred.url, usage=pred.usage))
    return out


async def _seed_with_start_page(cache: PageCache | None, root: Node) -> None:
    """Put the real start page under its URL before any prediction can claim that URL.

    The start page is the one state the search knows for certain; without it in the cache a
    branch that comes back to the start URL (``go_back`` from depth 1, a home link) would get
    what the world model imagines there. Not counted as a hit or a miss: those count the
    predictions that went through the cache, and this is none.
    """
    if cache is None or not root.url:
        return
    try:
        await cache.get_or_set(root.url, root.observation)
    except Exception:  # a broken cache degrades to no cache
        return


async def _score(
    models: Models, objective: str, items: list[ScoreInput], usage: list[Usage]
) -> list[Score | Exception]:
    if not items:
        return []
    try:
        scores = list(await models.scorer.score(objective, items))
    except Exception as exc:
        usage.append(_usage_of(exc))
        return [exc] * len(items)
    if len(scores) != len(items):
        err = ValueError(f"reward model returned {len(scores)} results for {len(items)} items")
        return [err] * len(items)
    out: list[Score | Exception] = []
    for s in scores:
        if isinstance(s, Exception):
            usage.append(_usage_of(s))  # per-item failures are distinct objects
        elif not isinstance(s, Score):
            s = TypeError(f"reward model returned {type(s).__name__}, not a Score")
        else:
            usage.append(s.usage)
            if not (isinstance(s.value, int | float) and math.isfinite(s.value) and 0.0 <= s.value <= 1.0):
                s = ValueError(f"reward value {s.value!r} is outside [0, 1]")
        out.append(s)
    return out


def _terminal_reason(value: float, action: str, depth: int, config: MCTSConfig) -> str | None:
    if value >= config.value_threshold:
        return TerminalReason.GOAL.value
    if _is_stop(action):
        return TerminalReason.STOP.value
    if depth >= config.max_depth:
        return TerminalReason.MAX_DEPTH.value
    return None


async def expand(
    tree: Tree,
    node_id: int,
    config: MCTSConfig,
    models: Models,
    cache: PageCache | None,
    rng: random.Random,
) -> Expansion:
    """Add the node's children; on failure mark the node unexpandable with the reason instead."""
    node = tree[node_id]
    exp = Expansion()
    usages: list[Usage] = []
    seed = node_seed(rng)
    state = node_state(tree, node, config, seed)

    try:
        proposal = await models.proposer.propose(state)
    except Exception as exc:
        node.unexpandable_reason = f"policy failed: {_describe(exc)}"
        exp.usage = _usage_of(exc)
        return exp
    if not isinstance(proposal, Proposal):
        node.unexpandable_reason = f"policy failed: returned {type(proposal).__name__}, not a Proposal"
        return exp
    usages.append(proposal.usage)
    cands, dropped = distinct_candidates(list(proposal.candidates or []))
    if not cands:
        why = proposal.error or (f"{dropped} malformed" if dropped else "the policy returned none")
        node.unexpandable_reason = f"no valid candidates ({why})"
        exp.usage = sum(usages, Usage())
        return exp

    if node.parent_id is None:
        await _seed_with_start_page(cache, node)
    preds = await _through_cache(cache, node, cands, await _predict(models, state, node, cands, usages), exp)
    items: list[ScoreInput] = []
    for j, (cand, pred) in enumerate(zip(cands, preds, strict=True)):
        if isinstance(pred, Prediction):
            step = HistoryStep(
                observation=node.observation, url=node.url, reasoning=cand.reasoning, action=cand.action
            )
            items.append(ScoreInput([*state.history, step], pred.observation, pred.url, child_seed(seed, j)))
    scores = iter(await _score(models, tree.objective, items, usages))

    errors: list[str] = []
    for cand, pred in zip(cands, preds, strict=True):
        fields: dict = {"action": cand.action, "reasoning": cand.reasoning}
        outcome: Score | Exception = pred if isinstance(pred, Exception) else next(scores)
        if isinstance(pred, Prediction):
            fields.update(observation=pred.observation, url=pred.url)
        if isinstance(outcome, Exception):
            role = "world model" if outcome is pred else "reward model"
            errors.append(f"{role} failed: {_describe(outcome)}")
            fields.update(terminal=True, terminal_reason=TerminalReason.FAILED.value, reason=errors[-1])
        else:
            value = float(outcome.value)
            reason = _terminal_reason(value, cand.action, node.depth + 1, config)
            fields.update(
                score=outcome.score,
                reason=outcome.reason,
                reward_value=value,
                value=value,
                visits=1,
                terminal=reason is not None,
                terminal_reason=reason,
            )
        exp.new_nodes.append(tree.add_child(node.id, **fields))

    node.expanded = True
    if not any(c.counted for c in exp.new_nodes):
        node.unexpandable_reason = f"every child failed ({errors[0]})"
    exp.usage = sum(usages, Usage())
    return exp


# --- backpropagation -----------------------------------------------------------------------------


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


# --- the loop ------------------------------------------------------------------------------------


async def run_iteration(
    tree: Tree, config: MCTSConfig, models: Models, cache: PageCache | None, iteration: int
) -> IterationReport:
    """One select-expand-backpropagate round, with the generator ``Random(f"{seed}:{iteration}")``."""
    rng = iteration_rng(config.seed, iteration)
    node = select(tree, config, rng)
    if node is None:
        return IterationReport(iteration=iteration, selected=None, stop=exhausted_reason(tree))
    exp = await expand(tree, node.id, config, models, cache, rng)
    updated = backpropagate(tree, node.id)
    return IterationReport(
        iteration=iteration,
        selected=node.id,
        new_nodes=exp.new_nodes,
        updated_nodes=updated,
        usage=exp.usage,
        cache_hits=exp.cache_hits,
        cache_misses=exp.cache_misses,
        goals=sum(1 for n in exp.new_nodes if n.terminal_reason == TerminalReason.GOAL),
    )


async def _call(fn: Callable | None, *args: object) -> object:
    if fn is None:
        return None
    result = fn(*args)
    return await result if inspect.isawaitable(result) else result


async def search(
    objective: str,
    root_page: str,
    root_url: str,
    models: Models,
    config: MCTSConfig,
    cache: PageCache | None,
    on_iteration: Callable[[IterationReport], Awaitable[None] | None] | None = None,
    should_cancel: Callable[[], Awaitable[bool] | bool] | None = None,
) -> SearchResult:
    """Run a whole search in process (the runner drives ``run_iteration`` itself to persist)."""
    tree = Tree.new(objective, root_page, root_url)
    progress = SearchProgress()
    reports: list[IterationReport] = []
    started = time.monotonic()
    while True:
        progress.elapsed_s = time.monotonic() - started
        if await _call(should_cancel):
            reason: StopReason | None = StopReason.CANCELLED
            break
        reason = check_budget(progress, config)
        if reason is not None:
            break
        report = await run_iteration(tree, config, models, cache, progress.iterations)
        record(progress, report, tree)
        if report.selected is not None:
            reports.append(report)
            await _call(on_iteration, report)
    return SearchResult(tree=tree, stop_reason=reason, progress=progress, reports=reports)
