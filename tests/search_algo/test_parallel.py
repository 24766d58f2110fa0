"""W leaves in flight per tree: WU-UCT selection, the batch's calls together, determinism for
(seed, W), and an outage in the middle of a batch that leaves the tree as it was."""

from __future__ import annotations

import asyncio
from collections import Counter

import pytest

from services.search.mcts import ModelOutage, Models, SearchProgress, StopReason, Tree, search, select_batch

from .invariants import check_tree
from .site import (
    OBJECTIVE,
    ScriptedFlatScorer,
    ScriptedPredictor,
    ScriptedProposer,
    ScriptedScorer,
    mcts_config,
    page_cache,
)


def run(coro):
    return asyncio.run(coro)


def new_tree(site) -> Tree:
    return Tree.new(OBJECTIVE, site.root.observation, site.root.url)


class FakeSlowPredictor(ScriptedPredictor):
    """The scripted world model behind a short wait, counting how many of its calls overlap."""

    def __init__(self, site, fail_on_call: int | None = None) -> None:
        super().__init__(site)
        self.in_flight = self.most_in_flight = self.started = 0
        self.fail_on_call = fail_on_call

    async def predict(self, state, actions):
        self.started += 1
        if self.started == self.fail_on_call:
            raise ModelOutage("world_model", "503 restarting")
        self.in_flight += 1
        self.most_in_flight = max(self.most_in_flight, self.in_flight)
        await asyncio.sleep(0.01)
        self.in_flight -= 1
        return await super().predict(state, actions)


def models_of(site, predictor=None) -> Models:
    return Models(ScriptedProposer(site), predictor or ScriptedPredictor(site), ScriptedScorer(site))


def searched(site, config, models=None, tree=None, progress=None, snapshots=None, cache=None):
    async def on_batch(report):
        if snapshots is not None:
            snapshots.append(tree_.to_dict())
        return True

    tree_ = tree or new_tree(site)
    cache = cache or page_cache()
    task = (OBJECTIVE, site.root.observation, site.root.url)
    models = models or models_of(site)
    return run(search(*task, models, config, cache, tree=tree_, progress=progress, on_batch=on_batch))


def shape(tree: Tree) -> list[tuple]:
    return [(n.id, n.parent_id, n.action, n.url, n.visits, round(n.value, 12)) for n in tree]


def test_wu_uct_spreads_a_batch_over_branches_by_counting_visits_in_flight():
    tree = Tree.new(OBJECTIVE, "page", "u")
    tree.root.expanded, tree.root.visits = True, 5
    a = tree.add_child(0, action="click [1]", reward_value=0.6, value=0.6, visits=2, expanded=True)
    b = tree.add_child(0, action="click [2]", reward_value=0.5, value=0.5, visits=2, expanded=True)
    for parent in (a, b):
        for i in range(2):
            tree.add_child(parent.id, action=f"click [{10 + i}]", reward_value=0.5, value=0.5, visits=1)
    config = mcts_config(exploration=1.0)
    one = select_batch(tree, config, iteration=0, width=1)
    assert [tree[p.node.parent_id].id for p in one] == [a.id]  # a has the higher UCB
    two = select_batch(tree, config, iteration=0, width=2)
    # a's first pick is in flight: its count lowers a's exploration term below b's; values stay
    assert [tree[p.node.parent_id].id for p in two] == [a.id, b.id]
    assert (a.visits, a.value, b.visits, b.value) == (2, 0.6, 2, 0.5)
    four = select_batch(tree, config, iteration=0, width=4)
    assert len({p.node.id for p in four}) == 4  # a picked leaf is closed for the rest of the batch
    assert len(select_batch(tree, config, iteration=0, width=8)) == 4  # only four leaves are open


def test_a_batch_sends_its_leaves_calls_together_and_keeps_the_invariants(site):
    predictor = FakeSlowPredictor(site)
    config = mcts_config(iterations=20, seed=3, parallel=4)
    selections: Counter[int] = Counter()
    tree = new_tree(site)

    async def on_batch(report):
        assert len(report.selected) <= 4 and len(set(report.selected)) == len(report.selected)
        selections.update(report.selected)
        check_tree(tree, config, selections)
        return True

    task = (OBJECTIVE, site.root.observation, site.root.url)
    result = run(
        search(*task, models_of(site, predictor), config, page_cache(), tree=tree, on_batch=on_batch)
    )
    assert result.stop_reason in (StopReason.ITERATIONS, StopReason.EXHAUSTED)
    assert predictor.most_in_flight >= 3  # the three children of the root were predicted at once
    assert any(len(r.selected) == 4 for r in result.reports)
    assert sum(len(r.selected) for r in result.reports) == result.progress.iterations


def test_the_same_seed_and_w_give_the_same_tree_in_fewer_wider_batches(site):
    four = searched(site, mcts_config(iterations=16, seed=5, parallel=4))
    again = searched(site, mcts_config(iterations=16, seed=5, parallel=4))
    one = searched(site, mcts_config(iterations=16, seed=5, parallel=1))
    assert shape(four.tree) == shape(again.tree)
    assert four.tree.to_dict() == again.tree.to_dict()
    # with every candidate scored alike the seed decides ties: the same seed repeats, another differs
    def tied(seed: int) -> list[tuple]:
        models = Models(ScriptedProposer(site), ScriptedPredictor(site), ScriptedFlatScorer(site))
        return shape(searched(site, mcts_config(iterations=6, seed=seed, parallel=4), models).tree)

    assert tied(5) == tied(5)
    assert tied(6) != tied(5)
    assert len(four.reports) < len(one.reports)
    # this small site is searched to exhaustion either way (W changing the tree: test_golden.py)
    assert four.stop_reason == one.stop_reason == StopReason.EXHAUSTED


def test_an_outage_in_the_middle_of_a_batch_leaves_the_tree_as_it_was_and_the_batch_reruns(site):
    config = mcts_config(iterations=16, seed=5, parallel=4)
    whole = searched(site, config, models_of(site, FakeSlowPredictor(site)))

    # the 3rd world-model call is the second of batch 2's three: the first one already answered
    flaky = FakeSlowPredictor(site, fail_on_call=3)
    tree, progress, snapshots, cache = new_tree(site), SearchProgress(), [], page_cache()
    with pytest.raises(ModelOutage):
        searched(site, config, models_of(site, flaky), tree, progress, snapshots, cache)
    assert len(snapshots) == 1 and tree.to_dict() == snapshots[-1]  # nothing of batch 2 was applied
    assert progress.iterations == 1

    resumed = searched(site, config, models_of(site, FakeSlowPredictor(site)), tree, progress, cache=cache)
    assert resumed.tree.to_dict() == whole.tree.to_dict()
    assert resumed.progress.iterations == whole.progress.iterations
