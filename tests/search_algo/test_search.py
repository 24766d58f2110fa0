"""WebMCTS on a scripted site of real Magento-admin pages (see site.py)."""

from __future__ import annotations

from collections import Counter

import pytest
from pydantic import ValidationError

from common.job_spec import JobSpec, SearchOptions, resolve
from common.schemas import Candidate
from common.settings import SearchSettings
from services.search.mcts import (
    MCTSConfig,
    Models,
    Proposal,
    SearchProgress,
    StopReason,
    TerminalReason,
    Tree,
    check_budget,
    search,
    select,
)
from services.seeds import iteration_rng

from .invariants import drive, goal_nodes, run
from .site import (
    GOAL_PATH,
    OBJECTIVE,
    ScriptedFlatScorer,
    ScriptedPredictor,
    ScriptedProposer,
    ScriptedScorer,
    mcts_config,
    page_cache,
    scripted_models,
)


def test_search_finds_the_goal_three_steps_deep_within_twelve_iterations(site):
    config = mcts_config(k=3, iterations=12, max_depth=6, seed=7)
    tree, reason, progress, _ = run(drive(site, config, cache=page_cache()))
    goals = goal_nodes(tree)
    assert goals, "no goal leaf within 12 iterations"
    assert [n.action for n in tree.path(goals[0].id)[1:]] == GOAL_PATH
    assert goals[0].observation == site.pages["product_reports"].observation
    assert reason == StopReason.ITERATIONS and progress.iterations == 12
    assert progress.goals == len(goals) and progress.best_value == 1.0


def test_stop_at_goal_ends_the_search_at_the_first_goal_leaf(site):
    config = mcts_config(iterations=50, stop_at_goal=True, seed=1)
    tree, reason, progress, reports = run(drive(site, config))
    assert reason == StopReason.GOAL
    assert len(goal_nodes(tree)) == 1 and reports[-1].goals == 1
    assert progress.iterations < 50


def test_every_iteration_keeps_the_tree_invariants_on_a_longer_search(site):
    # drive() checks the invariants after each iteration; here the tree also exhausts itself.
    config = mcts_config(iterations=60, max_depth=8, seed=3)
    tree, reason, progress, _ = run(drive(site, config, cache=page_cache()))
    assert reason == StopReason.EXHAUSTED and progress.iterations < 60
    assert all(n.terminal or n.unexpandable_reason or n.expanded for n in tree)
    dead_ends = [n for n in tree if n.unexpandable_reason]
    assert dead_ends and all("no valid candidates" in n.unexpandable_reason for n in dead_ends)
    assert {tree[n.id].url for n in dead_ends} <= {site.pages[k].url for k in ("product_237", "product_418")}


def test_stop_actions_are_leaves_on_the_parent_page_without_a_world_model_call(site):
    models = scripted_models(site)
    tree, *_ = run(drive(site, mcts_config(iterations=4, seed=0), models=models))
    stops = [n for n in tree if n.action and n.action.startswith("stop")]
    assert stops and all(n.terminal_reason == TerminalReason.STOP and not n.expanded for n in stops)
    for n in stops:
        assert n.observation == tree[n.parent_id].observation and n.url == tree[n.parent_id].url
    assert all(not a.startswith("stop") for _, actions in models.predictor.calls for a in actions)


def test_one_batched_call_per_role_per_expansion(site):
    models = scripted_models(site)
    tree, _, progress, reports = run(drive(site, mcts_config(iterations=6, seed=2), models=models))
    expansions = sum(1 for r in reports if r.new_nodes)
    assert len(models.proposer.calls) == progress.iterations
    assert len(models.predictor.calls) == expansions and len(models.scorer.calls) == expansions
    assert all(len(items) == 3 for items in models.scorer.calls)  # all children of one node together
    state = models.proposer.calls[-1]
    node = tree[state.node_id]
    assert state.history == tree.history(node.id) and state.url_history == tree.url_history(node.id)
    assert state.objective == OBJECTIVE


def test_all_children_at_value_zero_do_not_crash_and_ties_fall_to_the_generator(site):
    class ScriptedZeroScorer(ScriptedScorer):
        async def score(self, objective, items):
            return [s.__class__(1, "useless", 0.0, s.usage) for s in await super().score(objective, items)]

    models = Models(ScriptedProposer(site), ScriptedPredictor(site), ScriptedZeroScorer(site))
    tree, reason, progress, _ = run(drive(site, mcts_config(iterations=8, seed=5), models=models))
    assert reason == StopReason.ITERATIONS and progress.iterations == 8
    assert all(n.value == 0.0 for n in tree) and not goal_nodes(tree)
    assert len(tree) > 8


def test_no_candidates_marks_the_node_and_the_tree_is_exhausted(site):
    class ScriptedEmptyProposer:
        async def propose(self, state):
            return Proposal(candidates=[], error="shortfall: 0 of 3 replies parsed")

    models = Models(ScriptedEmptyProposer(), ScriptedPredictor(site), ScriptedScorer(site))
    tree, reason, progress, _ = run(drive(site, mcts_config(iterations=5), models=models))
    assert reason == StopReason.EXHAUSTED and progress.iterations == 1 and len(tree) == 1
    assert tree.root.unexpandable_reason == "no valid candidates (shortfall: 0 of 3 replies parsed)"
    assert tree.root.visits == 1 and not tree.root.expanded


def test_malformed_and_duplicate_candidates_are_dropped(site):
    class ScriptedSloppyProposer:
        async def propose(self, state):
            actions = [
                "click [1173]",
                " click [1173]",
                "click  [1173]",
                "klick [3]",
                "stop [N/A]",
                "stop [N/A] ",
            ]
            return Proposal(candidates=[Candidate(action=a) for a in actions])

    models = Models(ScriptedSloppyProposer(), ScriptedPredictor(site), ScriptedScorer(site))
    tree, *_ = run(drive(site, mcts_config(iterations=1), models=models))
    assert [c.action for c in tree.children(0)] == ["click [1173]", "stop [N/A]"]

    class ScriptedGarbageProposer:
        async def propose(self, state):
            return Proposal(candidates=[Candidate(action="klick [3]"), Candidate(action="")])

    models = Models(ScriptedGarbageProposer(), ScriptedPredictor(site), ScriptedScorer(site))
    tree, reason, *_ = run(drive(site, mcts_config(iterations=3), models=models))
    assert (
        tree.root.unexpandable_reason == "no valid candidates (2 malformed)"
        and reason == StopReason.EXHAUSTED
    )


def test_a_policy_answering_nonsense_marks_the_node_instead_of_crashing(site):
    class FakeNonsensePolicy:
        def __init__(self, answer):
            self.answer = answer

        async def propose(self, state):
            return self.answer

    cases = {
        "policy failed: returned NoneType, not a Proposal": None,
        "no valid candidates (the policy returned none)": Proposal(candidates=None),
        "no valid candidates (2 malformed)": Proposal(candidates=["click [1173]", {"action": "stop [x]"}]),
    }
    for reason, answer in cases.items():
        models = Models(FakeNonsensePolicy(answer), ScriptedPredictor(site), ScriptedScorer(site))
        tree, stop, *_ = run(drive(site, mcts_config(iterations=3), models=models))
        assert tree.root.unexpandable_reason == reason and stop == StopReason.EXHAUSTED


def test_a_raising_policy_marks_the_node_and_the_search_continues_elsewhere(site):
    class FakeFlakyPolicy(ScriptedProposer):
        async def propose(self, state):
            if state.url == site.pages["product"].url:
                raise RuntimeError("policy service returned 502")
            return await super().propose(state)

    models = Models(FakeFlakyPolicy(site), ScriptedPredictor(site), ScriptedScorer(site))
    tree, reason, _, _ = run(drive(site, mcts_config(iterations=20, seed=4), models=models))
    broken = [n for n in tree if n.url == site.pages["product"].url and n.unexpandable_reason]
    assert broken and all(
        n.unexpandable_reason == "policy failed: RuntimeError: policy service returned 502" for n in broken
    )
    assert any(n.url == site.pages["orders"].url and n.expanded for n in tree)  # went on elsewhere
    assert reason == StopReason.EXHAUSTED and not goal_nodes(tree)


def test_a_failing_world_model_records_failed_children_and_keeps_the_stop_child(site):
    class FakeDownWorldModel:
        async def predict(self, state, actions):
            raise ConnectionError("world model unreachable")

    models = Models(ScriptedProposer(site), FakeDownWorldModel(), ScriptedScorer(site))
    tree, reason, progress, _ = run(drive(site, mcts_config(iterations=5), models=models))
    failed = [c for c in tree.children(0) if c.failed]
    assert [c.action for c in failed] == ["click [1173]", "click [12]"]
    assert all(c.reason == "world model failed: ConnectionError: world model unreachable" for c in failed)
    assert all(c.visits == 0 and c.terminal for c in failed)
    stop = tree.children(0)[2]
    assert stop.counted and stop.terminal_reason == TerminalReason.STOP
    assert reason == StopReason.EXHAUSTED and progress.iterations == 1


def test_every_child_failing_marks_the_parent_unexpandable(site):
    class FakeDownWorldModel:
        async def predict(self, state, actions):
            raise ConnectionError("world model unreachable")

    class ScriptedNoStopProposer(ScriptedProposer):
        async def propose(self, state):
            p = await super().propose(state)
            return Proposal([c for c in p.candidates if not c.action.startswith("stop")], p.usage)

    models = Models(ScriptedNoStopProposer(site), FakeDownWorldModel(), ScriptedScorer(site))
    tree, reason, *_ = run(drive(site, mcts_config(iterations=5), models=models))
    assert tree.root.expanded and len(tree) == 3 and tree.root.value == 0.0
    assert tree.root.unexpandable_reason.startswith("every child failed (world model failed: ConnectionError")
    assert reason == StopReason.EXHAUSTED


def test_partial_world_model_and_reward_failures_fail_only_those_children(site):
    class FakeFlakyWorldModel(ScriptedPredictor):
        async def predict(self, state, actions):
            out = await super().predict(state, actions)
            return [
                ValueError("garbage page") if a == "click [12]" else p
                for a, p in zip(actions, out, strict=True)
            ]

    class FakeFlakyReward(ScriptedScorer):
        async def score(self, objective, items):
            out = await super().score(objective, items)
            bad = site.pages["product_sales"].url
            return [
                RuntimeError("judge timed out") if i.url == bad else s
                for i, s in zip(items, out, strict=True)
            ]

    models = Models(ScriptedProposer(site), FakeFlakyWorldModel(site), FakeFlakyReward(site))
    tree, reason, *_ = run(drive(site, mcts_config(iterations=10, seed=0), models=models))
    by_reason = Counter(n.reason for n in tree if n.failed)
    assert by_reason["world model failed: ValueError: garbage page"] == 1
    assert by_reason["reward model failed: RuntimeError: judge timed out"] == 1
    sales = next(n for n in tree if n.failed and n.reason.startswith("reward"))
    assert sales.observation == site.pages["product_sales"].observation  # the page is kept
    # the search went on below the healthy child and ended when nothing was left
    assert {n.url for n in tree if n.expanded} == {site.root.url, site.pages["product"].url}
    assert reason == StopReason.EXHAUSTED


def test_scores_outside_zero_one_and_short_batches_are_failures(site):
    class FakeBadValues(ScriptedScorer):
        async def score(self, objective, items):
            out = await super().score(objective, items)
            return [s.__class__(5, "great", 1.7, s.usage) for s in out]

    class FakeShortWorldModel(ScriptedPredictor):
        async def predict(self, state, actions):
            return (await super().predict(state, actions))[:1]

    tree, *_ = run(
        drive(
            site,
            mcts_config(iterations=1),
            models=Models(ScriptedProposer(site), ScriptedPredictor(site), FakeBadValues(site)),
        )
    )
    assert all(c.failed and "outside [0, 1]" in c.reason for c in tree.children(0))
    tree, *_ = run(
        drive(
            site,
            mcts_config(iterations=1),
            models=Models(ScriptedProposer(site), FakeShortWorldModel(site), ScriptedScorer(site)),
        )
    )
    assert [c.failed for c in tree.children(0)] == [True, True, False]
    assert "returned 1 results for 2 actions" in tree.children(0)[0].reason


def test_the_same_seed_gives_the_same_tree_node_for_node_and_another_seed_another(site):
    def tree_of(seed: int) -> dict:
        models = Models(ScriptedProposer(site), ScriptedPredictor(site), ScriptedFlatScorer(site))
        tree, *_ = run(drive(site, mcts_config(iterations=15, seed=seed), models=models, cache=page_cache()))
        return tree.to_dict()

    first = tree_of(11)
    assert tree_of(11) == first
    assert tree_of(12) != first  # the seed is used: a repeat is not just a constant search


def test_different_seeds_break_ties_differently(site):
    shapes = set()
    for seed in range(6):
        models = Models(ScriptedProposer(site), ScriptedPredictor(site), ScriptedFlatScorer(site))
        tree, *_ = run(drive(site, mcts_config(iterations=4, seed=seed), models=models))
        shapes.add(tuple((n.parent_id, n.action) for n in tree))
    assert len(shapes) > 1


def test_a_resumed_tree_continues_exactly_like_an_uninterrupted_one(site):
    config = mcts_config(iterations=14, seed=9)
    whole, *_ = run(drive(site, config, cache=page_cache()))

    cache = page_cache()
    part, _, progress, _ = run(drive(site, mcts_config(iterations=6, seed=9), cache=cache))
    stored = Tree.from_dict(part.to_dict())  # what the store would rebuild from its rows
    resumed, *_ = run(drive(site, config, cache=cache, tree=stored, start=progress.iterations))
    assert resumed.to_dict() == whole.to_dict()


def test_max_depth_makes_leaves_and_ends_the_search_with_max_depth(site):
    config = mcts_config(iterations=100, max_depth=2, seed=0)
    tree, reason, *_ = run(drive(site, config))
    assert max(n.depth for n in tree) == 2
    assert any(n.terminal_reason == TerminalReason.MAX_DEPTH for n in tree)
    assert reason == StopReason.MAX_DEPTH


def test_token_budget_stops_after_the_iteration_that_crosses_it(site):
    config = mcts_config(iterations=100, max_tokens=12_000, seed=0)
    _, reason, progress, reports = run(drive(site, config))
    assert reason == StopReason.TOKENS
    assert progress.total_tokens >= 12_000
    assert progress.total_tokens - reports[-1].usage.total_tokens < 12_000


def test_iteration_budget_runs_exactly_that_many_iterations(site):
    _, reason, progress, reports = run(drive(site, mcts_config(iterations=3, seed=0)))
    assert reason == StopReason.ITERATIONS and progress.iterations == 3 and len(reports) == 3
    with pytest.raises(ValidationError, match="iterations"):
        mcts_config(iterations=0)  # a job expands at least one leaf


def test_check_budget_order_and_each_reason():
    config = mcts_config(iterations=10, max_tokens=100, wall_time_s=5.0, stop_at_goal=True)
    assert check_budget(SearchProgress(), config) is None
    assert check_budget(SearchProgress(elapsed_s=5.0), config) == StopReason.WALL_TIME
    from common.schemas import Usage

    assert check_budget(SearchProgress(usage=Usage(prompt_tokens=100)), config) == StopReason.TOKENS
    assert check_budget(SearchProgress(iterations=10, elapsed_s=9), config) == StopReason.ITERATIONS
    assert check_budget(SearchProgress(iterations=10, goals=1), config) == StopReason.GOAL
    no_goal_stop = mcts_config(stop_at_goal=False)
    assert check_budget(SearchProgress(goals=3), no_goal_stop) is None


def test_the_loop_stops_at_the_wall_time_and_when_the_hook_says_so(site):
    task = (OBJECTIVE, site.root.observation, site.root.url)
    result = run(search(*task, scripted_models(site), mcts_config(wall_time_s=1e-9), page_cache()))
    assert result.stop_reason == StopReason.WALL_TIME and result.progress.iterations == 0

    seen = []

    async def on_batch(report):
        seen.append(report.iteration)
        return len(seen) < 2  # a cancel requested during the second batch

    config = mcts_config(iterations=20)
    result = run(search(*task, scripted_models(site), config, page_cache(), on_batch=on_batch))
    assert result.stop_reason == StopReason.CANCELLED and seen == [0, 1] and result.progress.iterations == 2


def test_select_prefers_unexpanded_children_then_ucb(site):
    tree = Tree.new(OBJECTIVE, "page", "u")
    tree.root.expanded, tree.root.visits = True, 5
    a = tree.add_child(0, action="click [1]", reward_value=0.9, value=0.9, visits=4, expanded=True)
    tree.add_child(a.id, action="click [2]", reward_value=0.5, value=0.5, visits=1)
    b = tree.add_child(0, action="click [3]", reward_value=0.1, value=0.1, visits=1)
    config = mcts_config(exploration=1.0)
    assert select(tree, config, iteration_rng(0, 0)).id == b.id  # unexpanded first, despite its value
    b.expanded = True
    b.unexpandable_reason = "no valid candidates"
    assert select(tree, config, iteration_rng(0, 0)).parent_id == a.id


def test_ucb_ties_are_broken_by_the_iteration_generator():
    tree = Tree.new(OBJECTIVE, "page", "u")
    tree.root.expanded, tree.root.visits = True, 1
    for i in range(4):
        tree.add_child(0, action=f"click [{i}]", reward_value=0.5, value=0.5, visits=1)
    config = mcts_config()
    picks = {select(tree, config, iteration_rng(seed, 0)).id for seed in range(20)}
    assert len(picks) > 1
    assert select(tree, config, iteration_rng(3, 2)).id == select(tree, config, iteration_rng(3, 2)).id


def test_the_search_config_is_the_job_specs_view_and_the_spec_holds_the_bounds():
    settings = SearchSettings(iterations=7, max_depth=4, exploration=0.7)
    config = MCTSConfig.of(resolve(settings.job_defaults(), SearchOptions(max_depth=5)))
    assert (config.iterations, config.max_depth, config.exploration) == (7, 5, 0.7)
    with pytest.raises(ValidationError, match="k"):
        JobSpec(k=0)
    with pytest.raises(ValidationError, match="depth"):
        JobSpec(depth=3)
    bad = {"iterations": "three", "k": 1.5, "max_tokens": -1, "exploration": None, "value_threshold": 2}
    for name, value in bad.items():
        with pytest.raises(ValidationError, match=name):
            JobSpec(**{name: value})
    with pytest.raises(ValidationError, match="max_depth"):
        SearchSettings(max_depth=0)  # a default out of bounds is refused when the settings load
    assert JobSpec(wall_time_s=3).wall_time_s == 3  # an int is a fine float
