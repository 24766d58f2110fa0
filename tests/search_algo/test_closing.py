"""Valuable trajectories that finish (issue 11): one that ends on the answer page without a stop is
given the policy's closing ``stop [answer]`` on that page, or is marked unfinished.

The policy here is a scripted stand-in for the policy service (``ScriptedClosingPolicy``): it
records what it was asked and answers with the candidates it was given.
"""

from __future__ import annotations

import asyncio

import pytest

from common.job_spec import JobSpec
from common.llm.scripted import ScriptedBackend
from common.schemas import Candidate
from common.settings import RewardSettings
from services.reward.role import Reward
from services.search.mcts import NodeState, Proposal, Tree
from services.search.trajectories import ExtractionConfig, extract, trajectory_rows

OBJECTIVE = "Who reviewed the blue kettle?"
HOME = "Tab 0 (current): Home\n\n[1] RootWebArea 'Home'\n\t[2] searchbox 'Search'"
RESULTS = (
    "Tab 0 (current): Results\n\n[10] RootWebArea 'Results'\n\t[11] link 'Blue kettle'\n\t[12] link 'Orders'"
)
KETTLE = "Tab 0 (current): Kettle\n\n[20] RootWebArea 'Kettle'\n\t[21] StaticText 'Reviewed by Ada and Bo'"
ORDERS = "Tab 0 (current): Orders\n\n[30] RootWebArea 'Orders'"
STOP = "stop [Ada, Bo]"


class ScriptedClosingPolicy:
    def __init__(self, *actions: str, fail: bool = False) -> None:
        self.actions = actions
        self.fail = fail
        self.asked: list[NodeState] = []

    async def propose(self, state: NodeState) -> Proposal:
        self.asked.append(state)
        if self.fail:
            raise RuntimeError("policy service down")
        return Proposal([Candidate(action=a, reasoning=f"Because {a}.") for a in self.actions])


def reflection_reply(messages, *, n, seed, temperature):
    return [
        "Let's think step-by-step. No reviews here. "
        "In summary, the next action I will perform is ```go_back```"
    ] * n


def kettle_tree() -> Tree:
    """home -> results -> kettle (the answer page, reached by a click scored 4, never expanded);
    beside kettle a failed sibling (orders)."""
    tree = Tree.new(OBJECTIVE, HOME, "http://shop.test/")
    results = tree.add_child(
        0, action="type [2] [kettle] [1]", reasoning="Search.", observation=RESULTS,
        url="http://shop.test/search", reward_value=0.5, value=0.6,
    )  # fmt: skip
    tree.add_child(
        results.id, action="click [11]", reasoning="Open it.", observation=KETTLE,
        url="http://shop.test/kettle", reward_value=0.75, value=0.75,
    )  # fmt: skip
    tree.add_child(
        results.id, action="click [12]", reasoning="Orders?", observation=ORDERS,
        url="http://shop.test/orders", reward_value=0.0, value=0.0,
    )  # fmt: skip
    return tree


def run(tree: Tree, policy: ScriptedClosingPolicy | None, **spec):
    config = ExtractionConfig.of(JobSpec(**spec))
    reflector = Reward(ScriptedBackend(reflection_reply), RewardSettings())
    return asyncio.run(extract(tree, config, reflector, proposer=policy))


def test_a_trajectory_that_stops_short_of_stop_gets_the_policys_closing_step() -> None:
    tree = kettle_tree()
    policy = ScriptedClosingPolicy("click [21]", STOP)
    result = run(tree, policy, k=4, seed=7)
    [valuable] = result.valuable
    assert valuable.finished and result.closed == 1
    last = valuable.steps[-1]
    assert (last.node_id, last.observation, last.url, last.action) == (
        2,
        KETTLE,
        "http://shop.test/kettle",
        STOP,
    )
    assert last.reasoning == f"Because {STOP}."
    assert [h.action for h in last.history] == ["type [2] [kettle] [1]", "click [11]"]
    assert len(valuable.steps) == len(valuable.node_path)  # one step beyond the tree's path
    [asked] = policy.asked
    assert (asked.observation, asked.url, asked.k, asked.node_id) == (KETTLE, "http://shop.test/kettle", 4, 2)
    assert asked.history == tree.history(2)


def test_the_rollback_beside_it_ends_in_the_same_closing_step_after_the_detour() -> None:
    result = run(kettle_tree(), ScriptedClosingPolicy(STOP))
    [rollback] = result.rollback
    assert rollback.finished and rollback.failed_node == 3
    last = rollback.steps[-1]
    assert last.action == STOP and last.node_id == 2
    assert [h.action for h in last.history] == [
        "type [2] [kettle] [1]",
        "click [12]",
        "go_back",
        "click [11]",
    ]


@pytest.mark.parametrize("candidates", [("click [21]",), ("click [21]", "stop [N/A]")])
def test_without_an_answering_stop_among_the_candidates_the_trajectory_is_unfinished(candidates) -> None:
    result = run(kettle_tree(), ScriptedClosingPolicy(*candidates))
    [valuable] = result.valuable
    assert not valuable.finished and result.closed == 0 and valuable.closing is None
    assert valuable.steps[-1].action == "click [11]"
    rows = trajectory_rows(OBJECTIVE, result.trajectories)
    assert [r["finished"] for r in rows] == [False, False]


def test_a_failed_closing_call_is_an_error_and_leaves_it_unfinished() -> None:
    result = run(kettle_tree(), ScriptedClosingPolicy(fail=True))
    assert not result.valuable[0].finished
    assert any("closing step for node 2 failed" in e and "policy service down" in e for e in result.errors)


def test_the_knob_off_asks_nothing() -> None:
    policy = ScriptedClosingPolicy(STOP)
    result = run(kettle_tree(), policy, closing_step=False)
    assert policy.asked == [] and not result.valuable[0].finished


def test_a_trajectory_that_ends_in_stop_is_finished_without_asking() -> None:
    tree = kettle_tree()
    tree.add_child(
        2, action=STOP, reasoning="Both named.", observation=KETTLE,
        url="http://shop.test/kettle", reward_value=1.0, value=1.0,
    )  # fmt: skip
    policy = ScriptedClosingPolicy(STOP)
    result = run(tree, policy)
    assert policy.asked == [] and all(t.finished for t in result.valuable)
    assert result.valuable[0].steps[-1].action == STOP


def test_the_trajectory_threshold_decides_what_is_valuable() -> None:
    # the authors' released code keeps leaves at 4.75 of 5 (0.9375 here): a score of 4 is not kept
    assert run(kettle_tree(), ScriptedClosingPolicy(STOP), trajectory_threshold=0.9375).valuable == []
    assert len(run(kettle_tree(), ScriptedClosingPolicy(STOP)).valuable) == 1  # the default 0.7 admits it
    # the failure threshold decides which sibling gives a rollback
    assert run(kettle_tree(), ScriptedClosingPolicy(STOP), failure_threshold=0.0).rollback == []
