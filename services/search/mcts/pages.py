"""Where a child's page comes from: the URL cache when its URL is known, else the world model.

The paper's cache is "a hash table that uses the URL as the key to store previously generated page
states", so every branch that reaches a URL sees one page. It saves model calls only if the URL is
known before the page is generated, so for each action, in this order:

1. **A URL known without a model** (``known_url``): ``goto`` its URL, ``go_back`` the previous
   page of the path, ``go_forward`` after a ``go_back`` the page gone back from, a tab switch to a
   tab whose page the path visited. Found in the cache: the cached page, no model call.
2. **URL first** (``Models.url_first``): the world model writes its reasoning and the ``URL:`` line
   and stops (``predict_urls``, a short completion); found in the cache: the cached page, the
   reply is never continued. Otherwise ``finish_pages`` continues the same reply to the page.
3. **One phase**: the world model writes the page and its URL in one call (``predict``).

Generated pages then pass through the cache in pick order (``through_cache``, one call for the
whole batch): the first page generated for a URL is the page of that URL. A URL equal to the
node's own (a tab switch or menu changing the page in place, a derived ``<url>#ws-...``) does not
identify the new state, so it is never looked up or stored. A cache that fails is no cache:
never a failed expansion.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING

from common.actions import ActionParseError, ActionType, parse_action
from common.cache import known_next_url, normalise_url
from common.observation import parse_observation
from common.schemas import Usage
from services.search.mcts.interfaces import (
    ModelOutage,
    ModelRefused,
    Models,
    NodeState,
    PageCache,
    Prediction,
    UrlGuess,
)
from services.search.mcts.tree import Node

if TYPE_CHECKING:
    from services.search.mcts.expand import _Plan


def known_url(state: NodeState, node: Node, action: str) -> str | None:
    """The URL ``action`` leads to from ``node`` when no model is needed to know it."""
    try:
        act = parse_action(action)
    except ActionParseError:
        return None
    if known := known_next_url(act, state.url_history):
        return known[0]
    if act.type is ActionType.GO_FORWARD and node.action == ActionType.GO_BACK.value and state.history:
        return state.history[-1].url  # the page the node went back from
    if act.type is ActionType.TAB_FOCUS:
        return _tab_url(state, node, act.tab_index)
    return None


def _tab_url(state: NodeState, node: Node, index: int | None) -> str | None:
    """The URL of the path's last page shown as tab ``index``'s title, when it is not the current tab."""
    tab = next((t for t in parse_observation(node.observation).tab_list if t.index == index), None)
    if tab is None or tab.current:
        return None
    for step in reversed(state.history):
        if step.url and parse_observation(step.observation).title == tab.title:
            return step.url
    return None


async def lookup(cache: PageCache | None, node: Node, urls: list[str]) -> list[str | None]:
    """The cached page of each URL for a child of ``node``, or None (one call to the cache)."""
    usable = [i for i, url in enumerate(urls) if url and not same_page_url(url, node.url)]
    found: list[str | None] = [None] * len(urls)
    if cache is None or not usable:
        return found
    try:
        pages = await cache.get_many([urls[i] for i in usable])
    except Exception:  # a broken cache degrades to no cache
        return found
    for i, page in zip(usable, pages, strict=False):
        found[i] = page if isinstance(page, str) and page.strip() else None
    return found


async def predict_pages(models: Models, cache: PageCache | None, plan: _Plan) -> None:
    """The plan's predictions, one per candidate, in order (``stop`` keeps the node's page)."""
    node, state = plan.pick.node, plan.state
    if node.parent_id is None:
        await seed_with_start_page(cache, node)
    slots: dict[int, Prediction | Exception] = {}
    known: dict[int, str] = {}
    for j, cand in enumerate(plan.candidates):
        if _is_stop(cand.action):
            slots[j] = Prediction(observation=node.observation, url=node.url)
        elif url := known_url(state, node, cand.action):
            known[j] = url
    for (j, url), page in zip(known.items(), await lookup(cache, node, list(known.values())), strict=True):
        if page:
            slots[j] = _from_cache(plan, page, url)
    rest = [j for j in range(len(plan.candidates)) if j not in slots]
    if rest and models.url_first:
        await _two_phases(models, cache, plan, rest, known, slots)
    elif rest:
        results = await _call(models.predictor.predict(state, _actions(plan, rest)), len(rest))
        slots.update(zip(rest, (_checked(plan, r) for r in results), strict=True))
    plan.predictions = [slots[j] for j in range(len(plan.candidates))]


async def _two_phases(
    models: Models,
    cache: PageCache | None,
    plan: _Plan,
    rest: list[int],
    known: dict[int, str],
    slots: dict[int, Prediction | Exception],
) -> None:
    node, state = plan.pick.node, plan.state
    ask = [j for j in rest if j not in known]  # a known URL that missed needs no guess
    guesses = await _call(models.predictor.predict_urls(state, _actions(plan, ask)), len(ask))
    drafts: dict[int, UrlGuess] = {j: UrlGuess(url=known[j], draft="") for j in rest if j in known}
    open_guesses: dict[int, UrlGuess] = {}
    for j, guess in zip(ask, guesses, strict=True):
        if isinstance(guess, Exception) or not isinstance(guess, UrlGuess):
            slots[j] = _checked(plan, guess)
            continue
        plan.usages.append(guess.usage)
        if guess.observation is not None:
            slots[j] = _checked(plan, Prediction(guess.observation, guess.url))
        else:
            open_guesses[j] = guess
    pages = await lookup(cache, node, [g.url for g in open_guesses.values()])
    for (j, guess), page in zip(open_guesses.items(), pages, strict=True):
        if page:
            slots[j] = _from_cache(plan, page, guess.url)
        else:
            drafts[j] = guess
    finish = sorted(drafts)
    if not finish:
        return
    pages = await _call(
        models.predictor.finish_pages(state, _actions(plan, finish), [drafts[j] for j in finish]), len(finish)
    )
    for j, page in zip(finish, pages, strict=True):
        slots[j] = _checked(plan, page)
        if isinstance(page, Prediction) and page.note:
            models.url_first = False  # the predictor cannot continue a reply: one phase from now on
            if page.note not in plan.result.notes:
                plan.result.notes.append(page.note)


async def through_cache(cache: PageCache | None, plans: list[_Plan]) -> None:
    """Every generated page of the batch through the cache in pick order, one call for them all:
    the first page written for a URL wins (see the module docstring)."""
    if cache is None:
        return
    slots = [
        (plan, j, pred)
        for plan in plans
        for j, (cand, pred) in enumerate(zip(plan.candidates, plan.predictions, strict=True))
        if isinstance(pred, Prediction)
        and not pred.cached
        and pred.url
        and not _is_stop(cand.action)
        and not same_page_url(pred.url, plan.pick.node.url)
    ]
    if not slots:
        return
    items = [(pred.url, pred.observation) for _, _, pred in slots]
    try:
        answers = list(await cache.get_or_set_many(items))
    except Exception:  # a broken cache degrades to no cache, never to a failed expansion
        answers = [(page, False) for _, page in items]
    if len(answers) != len(items):
        answers = [(page, False) for _, page in items]
    for (plan, j, pred), (page, hit) in zip(slots, answers, strict=True):
        if not isinstance(page, str) or not page.strip():
            page, hit = pred.observation, False
        if hit:
            plan.result.cache_hits += 1
        else:
            plan.result.cache_misses += 1
        plan.predictions[j] = Prediction(
            observation=page, url=pred.url, usage=pred.usage, page_cache="hit" if hit else "miss"
        )


async def seed_with_start_page(cache: PageCache | None, root: Node) -> None:
    """Put the real start page under its URL before any prediction can claim that URL.

    The start page is the one state the search knows for certain; without it in the cache a
    branch that comes back to the start URL (``go_back`` from depth 1, a home link) would get
    what the world model imagines there. Not counted as a hit or a miss: those count the
    predictions that went through the cache, and this is none.
    """
    if cache is None or not root.url:
        return
    with contextlib.suppress(Exception):  # a broken cache degrades to no cache
        await cache.get_or_set_many([(root.url, root.observation)])


def same_page_url(a: str, b: str) -> bool:
    try:
        return normalise_url(a) == normalise_url(b)
    except ValueError:
        return a == b


# --- helpers --------------------------------------------------------------------------------------


def _from_cache(plan: _Plan, page: str, url: str) -> Prediction:
    plan.result.cache_hits += 1
    plan.result.cache_saved += 1
    return Prediction(observation=page, url=url, cached=True, page_cache="hit")


def _actions(plan: _Plan, indexes: list[int]) -> list[str]:
    return [plan.candidates[j].action for j in indexes]


async def _call(call, expected: int) -> list:  # type: ignore[no-untyped-def]
    """A predictor call's results; its failure as a whole fails each of its items (once)."""
    try:
        results = list(await call)
    except (ModelOutage, ModelRefused):
        raise
    except Exception as exc:
        return [exc] * expected
    if len(results) != expected:
        return [ValueError(f"world model returned {len(results)} results for {expected} actions")] * expected
    return results


def _checked(plan: _Plan, result: object) -> Prediction | Exception:
    """A model result made a prediction or a failure, its tokens counted (an exception's once)."""
    if isinstance(result, Exception):
        if not any(u is result for u in plan.failures):
            plan.failures.append(result)
            usage = getattr(result, "usage", None)
            if isinstance(usage, Usage):
                plan.usages.append(usage)
        return result
    if not isinstance(result, Prediction):
        return TypeError(f"world model returned {type(result).__name__}, not a Prediction")
    plan.usages.append(result.usage)
    if not result.observation.strip():
        return ValueError("world model returned an empty page")
    return result


def _is_stop(action: str) -> bool:
    return parse_action(action).is_stop
