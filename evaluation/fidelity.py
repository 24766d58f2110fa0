"""World-model fidelity: predicted next pages against real ones, on held-out real transitions.

A real transition is (page, action, next page) recorded from a real browser: the shared
fixtures' ten Magento-admin transitions (WMA's sample, :func:`load_fixture_transitions`), the
collector's JSONL export (:func:`load_collected_transitions`), or the example site's task path
walked in Chromium (:func:`record_example_site_path`). The world model is anything with the
search's ``Predictor`` interface: the ``WorldModel`` role over any backend, the service over
HTTP (``evaluation.models``), or :class:`CopyPageWorldModel`, the scripted floor that predicts
"nothing changes" (the page before, the URL before), which every real model must beat.

Metrics per transition, averaged over transitions (macro):

- **page** precision / recall / F1: the predicted page against the real next page through
  ``common.observation.diff_observations(predicted, real)``. A *matched element* is an
  ``unchanged`` pair of that diff: an element of the predicted page and one of the real page
  aligned in document order with equal depth, role, name and properties (ids never count: they
  are renumbered on every load). Precision = matched / elements predicted, recall = matched /
  elements of the real page.
- **change** precision / recall / F1: what the action changed. The predicted change set is
  ``diff_observations(before, predicted)`` and the real one ``diff_observations(before, real)``;
  each change is ``(kind, content)`` with kind ``added`` / ``removed`` / ``changed`` and content
  the element's (depth, role, name, properties) (for ``changed`` the before and after content);
  two changes match when both are equal (multiset intersection). An empty set has precision 1
  (nothing claimed), and recall 1 when nothing changed; F1 is 0 when both are 0. The copy floor
  thus scores change recall 0 on every transition that changed the page.
- **URL exact match**: ``normalise_url(predicted) == normalise_url(real)`` (``common.cache``:
  scheme/host case, default port, fragment, query order), over transitions whose next URL is
  known (the fixtures give it only when the next step of the same task follows in the file).
- **ranking** (in the manner of WebDreamer's intrinsic evaluation): for a transition with an
  objective, the real action a* and ``alternatives`` other actions (clicks on other interactive
  elements of the page, drawn with ``random.Random(f"{seed}:{source}")``) are each predicted by
  the world model and the predicted page is scored by the reward model (``Scorer``: objective,
  the trajectory ending with that action, the predicted page). *Pairwise accuracy* is the mean
  over (a*, alternative) pairs of 1 if a*'s value is higher, 1/2 if equal, 0 if lower; *state
  accuracy* is the share of transitions where a*'s value is strictly above every alternative's.
  A failed prediction or score ranks below any value (two failures tie).

A prediction that fails (the role found no page in the reply) scores 0 on every page, change and
URL metric and is counted in ``failed``.
"""

from __future__ import annotations

import json
import random
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.actions import ActionParseError, parse_action
from common.cache import InvalidURLError, normalise_url
from common.observation import ObservationError, diff_observations, parse_observation
from common.schemas import HistoryStep, Usage
from services.search.mcts import NodeState, Prediction, Predictor, ScoreInput, Scorer

if TYPE_CHECKING:
    from browser_env import BrowserEnv, StaticServer

CLICKABLE = ("link", "button", "tab", "menuitem", "checkbox", "radio", "combobox", "DisclosureTriangle")


@dataclass(frozen=True)
class RealTransition:
    source: str  # where it came from: fixture:<task>:<step>, jsonl:<run>:<episode>:<step>, example:<i>
    objective: str  # "" when the source has none (collector runs): no ranking test then
    url_before: str
    observation_before: str
    action: str  # canonical WebArena action
    url_after: str | None  # None when the source does not record it
    observation_after: str
    history: tuple[HistoryStep, ...] = ()


def _canonical(action: str, where: str) -> str:
    try:
        return str(parse_action(action))
    except ActionParseError as exc:
        raise ValueError(f"{where}: action {action!r} does not parse: {exc}") from None


def load_fixture_transitions(path: str | Path) -> list[RealTransition]:
    """WMA's transition sample (``transitions_shopping_admin.json``): page, action, next page.

    Its records give the URL before each step; the URL after is the next record's URL when the
    same task's next step follows, else unknown. The earlier actions come without their pages, so
    the history given to the models is empty.
    """
    records = json.loads(Path(path).read_text(encoding="utf-8"))
    by_step = {(r["task_id"], r["step_idx"]): r for r in records}
    out = []
    for r in records:
        following = by_step.get((r["task_id"], r["step_idx"] + 1))
        where = f"{path} task {r['task_id']} step {r['step_idx']}"
        out.append(
            RealTransition(
                source=f"fixture:{r['task_id']}:{r['step_idx']}",
                objective=r.get("objective", ""),
                url_before=r["url"],
                observation_before=r["observation"],
                action=_canonical(r["current_action"], where),
                url_after=following["url"] if following else None,
                observation_after=r["next_state_acctree"],
            )
        )
    return out


def load_collected_transitions(path: str | Path, objective: str = "") -> list[RealTransition]:
    """The collector's JSONL export (``websynth collect --export``); ``objective`` for ranking."""
    from collection.records import iter_jsonl

    return [
        RealTransition(
            source=f"jsonl:{r.run_id}:{r.episode_index}:{r.step_index}",
            objective=objective,
            url_before=r.url_before,
            observation_before=r.observation_before,
            action=_canonical(r.action, f"{path} {r.run_id}:{r.episode_index}:{r.step_index}"),
            url_after=r.url_after,
            observation_after=r.observation_after,
        )
        for r in iter_jsonl(path)
    ]


def live_action(site_action: str, site_page: str, live_page: str) -> str:
    """The example site's action (ids of its shipped text pages) with the id Chromium gave that element.

    The element is found on the live page by role and name; ValueError if it is not there.
    """
    action = parse_action(site_action)
    if action.element_id is None:
        return str(action)
    target = parse_observation(site_page).get(action.element_id)
    if target is None:
        raise ValueError(f"{site_action}: no element [{action.element_id}] on the site's page")
    live = next(
        (e for e in parse_observation(live_page).elements if e.role == target.role and e.name == target.name),
        None,
    )
    if live is None:
        raise ValueError(f"{site_action}: no {target.role} {target.name!r} on the live page")
    return str(replace(action, element_id=live.id))


def record_example_site_path(env: BrowserEnv, server: StaticServer) -> list[RealTransition]:
    """The example task's shortest path, walked in Chromium: one real transition per step.

    The site serves its HTML at ``server``; each step's action is the site graph's, with the id
    of the same element on the live page (:func:`live_action`).
    """
    from example_site import load_site

    site = load_site()
    html = {p.url: p.html.name for p in site.pages.values()}
    path = site.shortest_path(site.task.start_url, site.task.goal_url) or []
    snap = env.reset(server.url(html[site.task.start_url]))
    history: list[HistoryStep] = []
    out = []
    for i, step in enumerate(path):
        action = live_action(step.action, site.page(step.url).text, snap.text)
        result = env.step(action)
        if not result.ok:
            raise RuntimeError(f"example site step {i} ({action}) failed in Chromium: {result.error}")
        out.append(
            RealTransition(
                source=f"example:{i}",
                objective=site.task.intent,
                url_before=snap.url,
                observation_before=snap.text,
                action=action,
                url_after=result.snapshot.url,
                observation_after=result.snapshot.text,
                history=tuple(history),
            )
        )
        history.append(HistoryStep(observation=snap.text, url=snap.url, action=action))
        snap = result.snapshot
    return out


class CopyPageWorldModel:
    """The scripted floor: every action leaves the page and the URL as they were."""

    name = "scripted/copy-the-page"

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        return [Prediction(observation=state.observation, url=state.url, usage=Usage()) for _ in actions]


# --- metrics ------------------------------------------------------------------------------------


@dataclass
class PRF:
    precision: float
    recall: float
    f1: float
    matched: int
    predicted: int
    real: int

    @classmethod
    def of(cls, matched: int, predicted: int, real: int) -> PRF:
        precision = matched / predicted if predicted else 1.0
        recall = matched / real if real else 1.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        return cls(precision, recall, f1, matched, predicted, real)

    @classmethod
    def zero(cls, real: int = 0) -> PRF:
        return cls(0.0, 0.0, 0.0, 0, 0, real)


def page_scores(predicted: str, real: str) -> PRF:
    """Elements of the predicted page matched in the real one (see the module docstring)."""
    pred, actual = parse_observation(predicted), parse_observation(real)
    matched = len(diff_observations(pred, actual).unchanged)
    return PRF.of(matched, len(pred.elements), len(actual.elements))


def _changes(before: str, after: str) -> Counter:
    diff = diff_observations(before, after)
    changes: Counter = Counter()
    changes.update(("added", e.key) for e in diff.added)
    changes.update(("removed", e.key) for e in diff.removed)
    changes.update(("changed", a.key, b.key) for a, b in diff.changed)
    return changes


def change_scores(before: str, predicted: str, real: str) -> PRF:
    """The predicted changes against the real ones (see the module docstring)."""
    pred, actual = _changes(before, predicted), _changes(before, real)
    return PRF.of(sum((pred & actual).values()), sum(pred.values()), sum(actual.values()))


def same_url(predicted: str, real: str) -> bool:
    try:
        return normalise_url(predicted) == normalise_url(real)
    except InvalidURLError:
        return False


# --- the run ------------------------------------------------------------------------------------


@dataclass
class Ranking:
    gold_value: float | None
    alternatives: list[tuple[str, float | None]]
    pairwise: float
    state_correct: bool


@dataclass
class TransitionResult:
    source: str
    action: str
    ok: bool
    error: str | None
    page: PRF
    changes: PRF
    url_exact: bool | None  # None: the real next URL is unknown
    predicted_url: str | None
    ranking: Ranking | None = None


def mean(values: Sequence[float]) -> float | None:
    return sum(values) / len(values) if values else None


@dataclass
class FidelityReport:
    world_model: str
    reward_model: str | None
    results: list[TransitionResult] = field(default_factory=list)
    calls: dict[str, Any] = field(default_factory=dict)  # model calls, failures, tokens by role

    def summary(self) -> dict[str, Any]:
        n = len(self.results)
        urls = [r.url_exact for r in self.results if r.url_exact is not None]
        ranked = [r.ranking for r in self.results if r.ranking is not None]
        return {
            "world_model": self.world_model,
            "reward_model": self.reward_model,
            "transitions": n,
            "failed": sum(not r.ok for r in self.results),
            "page_precision": mean([r.page.precision for r in self.results]),
            "page_recall": mean([r.page.recall for r in self.results]),
            "page_f1": mean([r.page.f1 for r in self.results]),
            "change_precision": mean([r.changes.precision for r in self.results]),
            "change_recall": mean([r.changes.recall for r in self.results]),
            "change_f1": mean([r.changes.f1 for r in self.results]),
            "url_exact": mean([float(u) for u in urls]),
            "url_known": len(urls),
            "ranking_pairwise": mean([r.pairwise for r in ranked]),
            "ranking_state": mean([float(r.state_correct) for r in ranked]),
            "ranked": len(ranked),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"summary": self.summary(), "calls": self.calls, "results": [asdict(r) for r in self.results]}


def alternatives_for(transition: RealTransition, count: int, seed: int) -> list[str]:
    """``count`` clicks on other interactive elements of the page before, drawn reproducibly."""
    try:
        page = parse_observation(transition.observation_before)
    except ObservationError:
        return []
    gold = parse_action(transition.action).element_id
    choices = [f"click [{e.id}]" for e in page.elements if e.role in CLICKABLE and e.id != gold]
    rng = random.Random(f"{seed}:{transition.source}")
    return rng.sample(choices, min(count, len(choices)))


def _value(score: Any) -> float | None:
    return None if isinstance(score, Exception) else float(score.value)


def _rank(gold: float | None, others: Sequence[float | None]) -> tuple[float, bool]:
    low = float("-inf")
    g = low if gold is None else gold
    pairs = [
        1.0 if g > (low if o is None else o) else 0.5 if g == (low if o is None else o) else 0.0
        for o in others
    ]
    return (sum(pairs) / len(pairs) if pairs else 0.0), bool(pairs) and all(p == 1.0 for p in pairs)


async def evaluate_transition(
    transition: RealTransition,
    predictor: Predictor,
    scorer: Scorer | None,
    *,
    alternatives: int = 2,
    seed: int = 0,
) -> TransitionResult:
    """Predict the real action (and, for ranking, the alternatives) and score what came back."""
    others = alternatives_for(transition, alternatives, seed) if scorer and transition.objective else []
    actions = [transition.action, *others]
    state = NodeState(
        objective=transition.objective,
        observation=transition.observation_before,
        url=transition.url_before,
        history=list(transition.history),
        url_history=[h.url for h in transition.history],
        seed=seed,
    )
    predictions = await predictor.predict(state, actions)
    gold = predictions[0]
    if isinstance(gold, Exception):
        result = TransitionResult(
            transition.source,
            transition.action,
            ok=False,
            error=f"{type(gold).__name__}: {gold}"[:300],
            page=PRF.zero(len(parse_observation(transition.observation_after).elements)),
            changes=PRF.zero(),
            url_exact=False if transition.url_after is not None else None,
            predicted_url=None,
        )
    else:
        result = TransitionResult(
            transition.source,
            transition.action,
            ok=True,
            error=None,
            page=page_scores(gold.observation, transition.observation_after),
            changes=change_scores(
                transition.observation_before, gold.observation, transition.observation_after
            ),
            url_exact=same_url(gold.url, transition.url_after) if transition.url_after is not None else None,
            predicted_url=gold.url,
        )
    if scorer is not None and transition.objective and others:
        items, index = [], []
        for j, (action, prediction) in enumerate(zip(actions, predictions, strict=True)):
            if isinstance(prediction, Exception):
                continue
            step = HistoryStep(
                observation=transition.observation_before, url=transition.url_before, action=action
            )
            items.append(
                ScoreInput(
                    trajectory=[*transition.history, step],
                    observation=prediction.observation,
                    url=prediction.url,
                    seed=seed + j,
                )
            )
            index.append(j)
        scores = await scorer.score(transition.objective, items) if items else []
        values: list[float | None] = [None] * len(actions)
        for j, score in zip(index, scores, strict=True):
            values[j] = _value(score)
        pairwise, state_correct = _rank(values[0], values[1:])
        result.ranking = Ranking(
            values[0], list(zip(others, values[1:], strict=True)), pairwise, state_correct
        )
    return result


async def evaluate_fidelity(
    transitions: Sequence[RealTransition],
    predictor: Predictor,
    scorer: Scorer | None,
    *,
    world_model: str,
    reward_model: str | None = None,
    alternatives: int = 2,
    seed: int = 0,
    rank: Callable[[RealTransition], bool] | None = None,
    on_result: Callable[[TransitionResult], None] | None = None,
) -> FidelityReport:
    """Every transition in order (one at a time: real backends serialise anyway).

    ``rank`` picks the transitions that get the ranking test (default: all with an objective);
    each costs ``1 + alternatives`` predictions and as many scores, the others one prediction.
    """
    report = FidelityReport(world_model=world_model, reward_model=reward_model)
    for transition in transitions:
        ranker = scorer if rank is None or rank(transition) else None
        result = await evaluate_transition(
            transition, predictor, ranker, alternatives=alternatives, seed=seed
        )
        report.results.append(result)
        if on_result is not None:
            on_result(result)
    return report
