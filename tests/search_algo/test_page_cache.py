"""Where a child's page comes from (``mcts/pages.py``): URLs known without a model, the URL-first
guess, the world model; the first page generated for a URL wins; in-place changes stay apart."""

from __future__ import annotations

import asyncio
import re
from dataclasses import replace

from common.schemas import Candidate, Usage
from services.search.mcts import (
    Models,
    NodeState,
    Prediction,
    Proposal,
    Score,
    Tree,
    UrlGuess,
    run_batch,
    search,
)
from services.search.mcts.pages import known_url

from .invariants import drive, goal_nodes, run
from .site import (
    OBJECTIVE,
    Edge,
    ScriptedPredictor,
    ScriptedProposer,
    ScriptedScorer,
    Site,
    mcts_config,
    page_cache,
    scripted_models,
)


def test_a_broken_cache_degrades_to_no_cache(site):
    class FakeDownCache:
        async def get_many(self, urls):
            raise ConnectionError("redis down")

        async def get_or_set_many(self, items):
            raise ConnectionError("redis down")

    tree, _, progress, _ = run(drive(site, mcts_config(iterations=30, seed=0), cache=FakeDownCache()))
    assert goal_nodes(tree) and progress.cache_hits == 0 and progress.cache_misses > 0


def test_two_branches_reaching_one_url_share_the_first_page(site):
    cache = page_cache()
    tree, _, progress, reports = run(drive(site, mcts_config(iterations=30, seed=0), cache=cache))
    product = [n for n in tree if n.url == site.pages["product"].url and n.action == "click [1173]"]
    assert len(product) == 2 and product[0].parent_id != product[1].parent_id
    # the sales-menu branch imagined another page for this URL; the first page generated won
    assert product[0].observation == product[1].observation == site.pages["product"].observation
    assert progress.cache_hits == cache.hits == sum(r.cache_hits for r in reports) >= 1
    # the cache also holds the start page, stored before the first prediction (not counted)
    assert progress.cache_misses == cache.misses - 1 == len(cache.store) - 1


def test_without_a_cache_the_second_branch_keeps_its_own_page(site):
    tree, _, progress, _ = run(drive(site, mcts_config(iterations=30, seed=0), cache=None))
    pages = {n.observation for n in tree if n.url == site.pages["product"].url and n.action == "click [1173]"}
    assert len(pages) == 2 and progress.cache_hits == progress.cache_misses == 0


class _InPlaceSite:
    """Two levels on one URL: the root navigates to /list, then a tab click on /list changes it in place."""

    list_url = "http://shop.test/list"
    head = "Tab 0 (current): List\n\n[1] RootWebArea 'List' focused: True\n"
    list_page = head + "\t[2] tab 'Reviews' selected: False"
    reviews_page = head + "\t[2] tab 'Reviews' selected: True"

    class ScriptedInPlaceProposer:
        async def propose(self, state):
            action = "click [5]" if state.depth == 0 else "click [2]"
            return Proposal([Candidate(action=action, reasoning="go on")])

    class ScriptedInPlacePredictor:
        async def predict(self, state, actions):
            page = _InPlaceSite.list_page if state.depth == 0 else _InPlaceSite.reviews_page
            return [Prediction(observation=page, url=_InPlaceSite.list_url) for _ in actions]

    class ScriptedInPlaceScorer:
        async def score(self, objective, items):
            return [Score(score=3, reason="ok", value=0.5) for _ in items]


def test_an_in_place_change_on_the_same_url_is_not_replaced_by_the_cached_page():
    site = _InPlaceSite
    models = Models(
        site.ScriptedInPlaceProposer(), site.ScriptedInPlacePredictor(), site.ScriptedInPlaceScorer()
    )
    root = "Tab 0 (current): Home\n\n[1] RootWebArea 'Home' focused: True\n\t[5] link 'List'"
    tree = Tree.new("read the reviews", root, "http://shop.test/")
    cache = page_cache()
    config = mcts_config(iterations=2, seed=0, k=1)
    first = run(run_batch(tree, config, models, cache, 0, 1))
    second = run(run_batch(tree, config, models, cache, 1, 1))
    (listing,) = first.new_nodes
    (reviews,) = second.new_nodes
    assert listing.url == reviews.url == site.list_url
    # the navigation to /list went through the cache; the tab click on /list did not
    assert (first.cache_misses, second.cache_hits, second.cache_misses) == (1, 0, 0)
    assert reviews.observation == site.reviews_page != listing.observation


def test_a_go_back_to_the_start_url_gets_the_real_start_page(site):
    imagined = re.sub(r"\[(\d+)\]", lambda m: f"[{int(m.group(1)) + 500}]", site.root.observation)
    edges = dict(site.edges)
    edges["product"] = [*site.edges["product"], Edge("go_back", "dashboard", "Back to the start.", imagined)]
    here = Site(site.pages, edges)
    result = asyncio.run(
        search(
            OBJECTIVE,
            here.root.observation,
            here.root.url,
            scripted_models(here),
            mcts_config(iterations=6, seed=0),
            page_cache(),
        )
    )
    backs = [n for n in result.tree if n.action == "go_back"]
    home = [n for n in backs if n.url == here.root.url]
    assert home, "the search never went back from the product page to the start"
    assert all(n.observation == here.root.observation for n in home)
    # a go_back's URL is the previous page of its path, known without the world model: the page
    # is the cache's (the product reached from the sales menu goes back to the sales menu)
    for n in backs:
        assert n.url == result.tree[result.tree[n.parent_id].parent_id].url
    assert sum(r.cache_saved for r in result.reports) >= len(backs)


# --- URLs known without a model -------------------------------------------------------------------


def _state(tree: Tree, node_id: int) -> NodeState:
    node = tree[node_id]
    return NodeState(OBJECTIVE, node.observation, node.url, tree.history(node_id), tree.url_history(node_id))


def test_the_urls_an_action_names_or_the_path_implies_are_known_without_a_model():
    home = "Tab 0 (current): Home\n\n[1] RootWebArea 'Home' focused: True\n\t[2] link 'List'"
    listing = "Tab 0: Home\nTab 1 (current): List\n\n[1] RootWebArea 'List' focused: True\n\t[3] link 'Item'"
    tree = Tree.new(OBJECTIVE, home, "http://shop.test/")
    opened = tree.add_child(0, action="click [2]", observation=listing, url="http://shop.test/list")
    back = tree.add_child(opened.id, action="go_back", observation=home, url="http://shop.test/")
    state = _state(tree, opened.id)
    assert known_url(state, opened, "goto [http://shop.test/cart]") == "http://shop.test/cart"
    assert known_url(state, opened, "go_back") == "http://shop.test/"  # the previous page of the path
    assert known_url(state, opened, "tab_focus [0]") == "http://shop.test/"  # a tab the path visited
    assert known_url(state, opened, "tab_focus [1]") is None  # the current tab: an in-place change
    assert known_url(state, opened, "go_forward") is None  # nothing was gone back from
    assert known_url(_state(tree, back.id), back, "go_forward") == "http://shop.test/list"
    assert known_url(state, opened, "click [3]") is None  # only the world model knows


def test_a_cached_page_whose_url_is_known_costs_no_world_model_call(site):
    edges = dict(site.edges)
    edges["product"] = [*site.edges["product"], Edge("go_back", "dashboard", "Back to the start.")]
    here = Site(site.pages, edges)
    models = scripted_models(here)
    tree, _, progress, reports = run(drive(here, mcts_config(iterations=8, seed=0), models, page_cache()))
    backs = [n for n in tree if n.action == "go_back"]
    assert backs and all(n.observation == tree[tree[n.parent_id].parent_id].observation for n in backs)
    sent = [action for _, actions in models.predictor.calls for action in actions]
    assert "go_back" not in sent  # every go_back's page came from the cache
    assert progress.cache_saved == sum(r.cache_saved for r in reports) == len(backs)


# --- URL first ------------------------------------------------------------------------------------


class FakeTwoPhasePredictor(ScriptedPredictor):
    """The scripted world model in two phases: a short reply up to the URL, then its page."""

    def __init__(self, site, note: str = "") -> None:
        super().__init__(site)
        self.guessed: list[str] = []
        self.finished: list[str] = []
        self.one_phase: list[str] = []
        self.note = note

    async def predict(self, state, actions):
        self.one_phase += actions
        return await super().predict(state, actions)

    async def predict_urls(self, state, actions):
        self.guessed += actions
        return [
            p
            if isinstance(p, Exception)
            else UrlGuess(p.url, f"reasoning for {a}", Usage(completion_tokens=5))
            for a, p in zip(actions, await super().predict(state, actions), strict=True)
        ]

    async def finish_pages(self, state, actions, guesses):
        self.finished += actions
        pages = await super().predict(state, actions)
        return [p if isinstance(p, Exception) else replace(p, note=self.note) for p in pages]


def test_url_first_builds_the_same_tree_and_generates_only_the_pages_the_cache_misses(site):
    config = mcts_config(iterations=30, seed=0)
    one_phase = scripted_models(site)
    whole, *_ = run(drive(site, config, one_phase, page_cache()))
    two = FakeTwoPhasePredictor(site)
    models = Models(ScriptedProposer(site), two, ScriptedScorer(site), url_first=True)
    tree, _, progress, _ = run(drive(site, config, models, page_cache()))
    assert tree.to_dict() == whole.to_dict()
    asked = sum(len(actions) for _, actions in one_phase.predictor.calls)
    assert len(two.guessed) == asked and len(two.finished) == asked - progress.cache_saved
    assert progress.cache_saved >= 1 and two.one_phase == []


def test_a_predictor_that_cannot_continue_a_reply_turns_url_first_off_and_says_so(site):
    two = FakeTwoPhasePredictor(site, note="the backend could not continue a reply")
    models = Models(ScriptedProposer(site), two, ScriptedScorer(site), url_first=True)
    _, _, _, reports = run(drive(site, mcts_config(iterations=6, seed=0), models, page_cache()))
    assert not models.url_first
    assert reports[0].notes == ["the backend could not continue a reply"] and not reports[1].notes
    assert len(two.finished) == len(two.guessed) and two.one_phase  # one phase after the first batch
