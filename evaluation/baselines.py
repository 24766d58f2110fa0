"""Equal-budget baselines for synthesis: greedy and best-of-N against WebMCTS at the same model calls.

All three search the same task through the same three model interfaces (the search's
``Proposer`` / ``Predictor`` / ``Scorer``; ``evaluation.models`` meters them), in imagination as
WebMCTS does: the world model predicts each next page, the reward model scores it, ``stop`` is not
sent to the world model (its page is the current one). The budget is counted in model calls, one
per request (a role's retries are inside its call).

- **WebMCTS** runs first (``services.search.mcts.search`` with the given config); its calls are
  the budget ``B`` of the other two.
- **greedy**: one rollout from the start page, one candidate per step (the policy's first, asked
  with ``k=1``), no search: propose, predict, score, until ``stop``, a goal value, ``max_depth``,
  or the budget. It may use fewer calls than ``B``: it has nothing to spend them on.
- **best-of-N**: rollouts like greedy but sampled (each with its own seed, so a sampling policy
  takes other paths), started while a whole step still fits in the remaining budget; the rollout
  with the best reward value is kept. ``N`` is how many fit.

Reported per method, with one definition for all three: calls and tokens used; the best value,
the highest reward value of any scored step (a tree node; a rollout step); whether a goal was
reached (that value at or above ``value_threshold``, the search's goal rule); and the actions
leading to that best step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from common.actions import ActionParseError, parse_action
from common.schemas import HistoryStep
from evaluation.models import Meter
from services.search.mcts import MCTSConfig, Models, NodeState, Prediction, Score, ScoreInput, search

STEP_CALLS = 3  # one propose, one predict, one score (a stop step needs only two)


@dataclass
class Task:
    objective: str
    start_page: str
    start_url: str = ""


@dataclass
class Rollout:
    actions: list[str] = field(default_factory=list)
    values: list[float] = field(default_factory=list)
    ended: str = ""  # stop | goal | max_depth | budget | policy_failed | model_failed

    @property
    def best_value(self) -> float:
        return max(self.values, default=0.0)

    @property
    def best_actions(self) -> list[str]:
        """The actions up to the rollout's best step (the tree's "path to its best node")."""
        if not self.values:
            return []
        return self.actions[: self.values.index(self.best_value) + 1]


@dataclass
class BaselineResult:
    method: str
    calls: int
    tokens: int
    best_value: float
    goal_reached: bool
    best_actions: list[str]
    rollouts: int = 1
    detail: dict[str, Any] = field(default_factory=dict)


class RecordingScorer:
    """A Scorer that remembers the best value it returned (what the search has found)."""

    def __init__(self, scorer: Any) -> None:
        self._scorer = scorer
        self.best = 0.0

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        scores = await self._scorer.score(objective, items)
        for s in scores:
            if not isinstance(s, Exception):
                self.best = max(self.best, s.value)
        return scores


def _limits(config: MCTSConfig) -> dict[str, Any]:
    return {"max_depth": config.max_depth, "value_threshold": config.value_threshold}


def _is_stop(action: str) -> bool:
    try:
        return parse_action(action).is_stop
    except ActionParseError:
        return False


async def rollout(
    task: Task,
    models: Models,
    meter: Meter,
    *,
    budget: int,
    max_depth: int,
    value_threshold: float,
    seed: int,
) -> Rollout:
    """One trajectory in imagination, one candidate per step (see the module docstring)."""
    run = Rollout()
    page, url = task.start_page, task.start_url
    history: list[HistoryStep] = []
    for depth in range(max_depth):
        if budget - meter.total_calls < STEP_CALLS:
            run.ended = "budget"
            return run
        state = NodeState(
            objective=task.objective,
            observation=page,
            url=url,
            history=list(history),
            url_history=[h.url for h in history],
            node_id=depth,
            depth=depth,
            k=1,
            seed=seed * 1000 + depth,
        )
        try:
            proposal = await models.proposer.propose(state)
        except Exception:
            run.ended = "policy_failed"
            return run
        if not proposal.candidates:
            run.ended = "policy_failed"
            return run
        candidate = proposal.candidates[0]
        action = candidate.action
        if _is_stop(action):
            next_page, next_url = page, url
        else:
            (prediction,) = await models.predictor.predict(state, [action])
            if not isinstance(prediction, Prediction):
                run.ended = "model_failed"
                return run
            next_page, next_url = prediction.observation, prediction.url
        step = HistoryStep(observation=page, url=url, reasoning=candidate.reasoning, action=action)
        (score,) = await models.scorer.score(
            task.objective,
            [ScoreInput(trajectory=[*history, step], observation=next_page, url=next_url, seed=state.seed)],
        )
        if not isinstance(score, Score):
            run.ended = "model_failed"
            return run
        run.actions.append(action)
        run.values.append(score.value)
        history.append(step)
        page, url = next_page, next_url
        if score.value >= value_threshold:
            run.ended = "goal"
            return run
        if _is_stop(action):
            run.ended = "stop"
            return run
    run.ended = "max_depth"
    return run


async def greedy(
    task: Task, models: Models, meter: Meter, *, budget: int, config: MCTSConfig
) -> BaselineResult:
    run = await rollout(task, models, meter, budget=budget, **_limits(config), seed=config.seed)
    return BaselineResult(
        "greedy",
        meter.total_calls,
        meter.total_tokens,
        run.best_value,
        run.best_value >= config.value_threshold,
        run.best_actions,
        detail={"ended": run.ended, "values": run.values},
    )


async def best_of_n(
    task: Task, models: Models, meter: Meter, *, budget: int, config: MCTSConfig
) -> BaselineResult:
    runs: list[Rollout] = []
    while budget - meter.total_calls >= STEP_CALLS:
        runs.append(
            await rollout(
                task,
                models,
                meter,
                budget=budget,
                max_depth=config.max_depth,
                value_threshold=config.value_threshold,
                seed=config.seed + len(runs),
            )
        )
        if not runs[-1].actions:  # the policy gave nothing: another seed will not either
            break
    best = max(runs, key=lambda r: r.best_value, default=Rollout())  # the first of equals
    return BaselineResult(
        "best-of-n",
        meter.total_calls,
        meter.total_tokens,
        best.best_value,
        best.best_value >= config.value_threshold,
        best.best_actions,
        rollouts=len(runs),
        detail={"best_values": [r.best_value for r in runs], "ended": [r.ended for r in runs]},
    )


async def webmcts(task: Task, models: Models, meter: Meter, config: MCTSConfig) -> BaselineResult:
    recorder = RecordingScorer(models.scorer)
    result = await search(
        task.objective,
        task.start_page,
        task.start_url,
        Models(proposer=models.proposer, predictor=models.predictor, scorer=recorder),
        config,
        None,
    )
    best_line = _best_line(result)
    return BaselineResult(
        "webmcts",
        meter.total_calls,
        meter.total_tokens,
        recorder.best,
        recorder.best >= config.value_threshold,
        best_line,
        rollouts=config.iterations,
        detail={"stop_reason": str(getattr(result.stop_reason, "value", result.stop_reason))},
    )


def _best_line(result: Any) -> list[str]:
    """The actions to the tree's most valuable node (by its reward value); [] if the tree has none."""
    tree = getattr(result, "tree", None)
    nodes = list(getattr(tree, "nodes", {}).values()) if tree is not None else []
    scored = [n for n in nodes if getattr(n, "action", None) and getattr(n, "reward_value", None) is not None]
    if not scored:
        return []
    best = max(scored, key=lambda n: n.reward_value)
    return [n.action for n in tree.path(best.id) if n.action]


async def compare(
    task: Task, make_models: Callable[[Meter], Models], config: MCTSConfig
) -> list[BaselineResult]:
    """WebMCTS, then greedy and best-of-N on its budget; each method gets fresh meters and models."""
    meter = Meter()
    results = [await webmcts(task, make_models(meter), meter, config)]
    budget = results[0].calls
    for method in (greedy, best_of_n):
        meter = Meter()
        results.append(await method(task, make_models(meter), meter, budget=budget, config=config))
    for r in results:
        r.detail["budget"] = budget
    return results
