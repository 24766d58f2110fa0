"""Trajectory extraction (paper section 3.3) on hand-built trees and on a real search's tree."""

from __future__ import annotations

import asyncio
import json
import re
from collections import Counter

import pytest

from common.job_spec import JobSpec
from common.llm.scripted import ScriptedBackend
from common.prompts import policy_messages, policy_reply
from common.schemas import ReflectionRequest
from common.settings import RewardSettings
from services.reward.role import Reward
from services.search.mcts import TerminalReason, Tree, search
from services.search.trajectories import (
    ActionView,
    ExtractionConfig,
    TextSimilarityComparer,
    extract,
    is_failed,
    jsonl_line,
    prune,
    sft_records,
    trajectory_rows,
    valuable_trajectories,
)

from .records import validate_record
from .site import OBJECTIVE, mcts_config, page_cache, scripted_models


def run(coro):
    return asyncio.run(coro)


def renumber(page: str, offset: int = 1000) -> str:
    """The same page with every element id shifted, as a world model renumbers them."""
    return re.sub(r"\[(\d+)\]", lambda m: f"[{int(m.group(1)) + offset}]", page)


def reflection_reply(messages, *, n, seed, temperature):
    """The judge's answer in the paper's format (the real Reward role parses it)."""
    return [
        "Let's think step-by-step. This page does not show the bestseller report, so that action "
        "cannot complete the task. In summary, the next action I will perform is ```go_back```"
    ] * n


class FakeRecordingReflector:
    """The real reward role on a scripted backend, remembering what it was asked."""

    def __init__(self) -> None:
        self.role = Reward(ScriptedBackend(reflection_reply), RewardSettings())
        self.requests: list[ReflectionRequest] = []

    async def reflect(self, req):
        self.requests.append(req)
        return await self.role.reflect(req)


@pytest.fixture(scope="module")
def searched(site):
    """A real search on the scripted site: two valuable branches and their failed siblings."""
    result = run(
        search(
            OBJECTIVE,
            site.root.observation,
            site.root.url,
            scripted_models(site),
            mcts_config(iterations=30, seed=0),
            page_cache(),
        )
    )
    return result.tree


def key(site, node):
    return next(p.key for p in site.pages.values() if p.url == node.url)


# --- the comparer -------------------------------------------------------------------------------


def test_default_comparer_judges_trivial_text_and_page_differences(site):
    page = site.pages["product"].observation
    other = site.pages["orders"].observation
    cmp = TextSimilarityComparer()

    def same(a, b, pa=page, pb=page):
        return run(cmp.redundant(ActionView(a, pa), ActionView(b, pb)))

    assert same("click [12]", "click [12]")
    assert not same("click [12]", "click [13]")
    assert same("type [2255] [Yoga strap] [1]", "type [2255] [yoga  strap!] [1]", pb=renumber(page))
    assert same("type [2255] [yoga strap 6 foot] [1]", "type [2255] [yoga strap 6 feet] [1]")
    assert not same("type [2255] [yoga strap] [1]", "type [2255] [yoga mat] [1]")
    assert not same("type [2255] [yoga strap] [1]", "type [2255] [Yoga strap] [1]", pb=other)
    assert not same("type [2255] [yoga strap] [1]", "type [2256] [yoga strap] [1]")
    assert not same("type [2255] [yoga strap] [1]", "type [2255] [yoga strap] [0]")
    assert same("stop [N/A]", "stop [n/a]") and not same("stop [42]", "stop [17]")


# --- pruning ------------------------------------------------------------------------------------


def pruning_tree(site) -> Tree:
    page = site.pages["product"].observation
    tree = Tree.new(OBJECTIVE, site.root.observation, site.root.url)
    a = tree.add_child(0, action="type [2255] [yoga strap] [1]", observation=page, value=0.5, visits=3)
    tree.add_child(
        a.id, action="click [1310]", observation=site.pages["product_sales"].observation, value=0.5
    )
    tree.add_child(
        a.id, action="click [1330]", observation=site.pages["product_reports"].observation, value=0.9
    )
    b = tree.add_child(
        0, action="type [2255] [Yoga  Strap!] [1]", observation=renumber(page), value=0.8, visits=2
    )
    tree.add_child(  # on b's renumbered page, SALES is [2310]
        b.id, action="click [2310]", observation=site.pages["product_sales"].observation, value=0.6
    )
    c = tree.add_child(0, action="click [12]", observation=site.pages["sales_menu"].observation, value=0.3)
    c1 = tree.add_child(
        c.id, action="click [12]", observation=site.pages["sales_menu"].observation, value=0.3
    )
    tree.add_child(c1.id, action="click [466]", observation=site.pages["orders"].observation, value=0.2)
    tree.add_child(0, action="type [2255] [yoga mat] [1]", observation=page, value=0.1)
    tree.add_child(
        0, action="click [1173]", terminal=True, terminal_reason="failed", reason="world model failed"
    )
    return tree


def test_prune_merges_duplicates_into_the_kept_sibling_and_repeats_into_the_parent(site):
    tree = pruning_tree(site)
    before = tree.to_dict()
    result = run(prune(tree))
    pruned = result.tree
    assert tree.to_dict() == before  # the search tree is not touched

    # 1 ("yoga strap") is redundant with 4 ("Yoga  Strap!", more valuable): 4 is kept and adopts
    # 2 and 3, their ids re-pointed at 4's renumbered page; 2 (now "click [2310]") then
    # duplicates 4's own "click [2310]" (5, more valuable).
    # 7 repeats its parent 6's "click [12]": 7 goes, its child 8 moves up to 6.
    assert result.merged == {1: 4, 2: 5, 7: 6}
    assert result.resolve(2) == 5 and result.resolve(9) == 9
    assert pruned[0].children == [4, 6, 9, 10]
    assert pruned[4].children == [3, 5] and pruned[6].children == [8]
    assert pruned[8].parent_id == 6 and pruned[8].depth == 2
    assert pruned[3].parent_id == 4 and pruned[3].depth == 2
    assert pruned[3].action == "click [2330]" and tree[3].action == "click [1330]"
    assert sorted(n.id for n in pruned) == [0, 3, 4, 5, 6, 8, 9, 10]
    Tree.from_nodes(pruned.objective, [n for n in pruned], sequential=False)  # links and depths consistent
    assert {n.id: n.children for n in Tree.from_dict(pruned.to_dict(), sequential=False)} == {
        n.id: n.children for n in pruned
    }


def test_prune_uses_the_pluggable_comparer(site):
    class ScriptedEverythingRedundant:
        def __init__(self):
            self.pairs = []

        async def redundant(self, a, b):
            self.pairs.append((a.action, b.action))
            return True

    tree = pruning_tree(site)
    comparer = ScriptedEverythingRedundant()
    pruned = run(prune(tree, comparer)).tree
    assert comparer.pairs  # it was asked
    # everything but the failed child collapses into one chain below the root
    assert all(len([c for c in pruned.children(n.id) if not c.failed]) <= 1 for n in pruned)
    assert any(n.failed for n in pruned.children(0))


# --- valuable trajectories ----------------------------------------------------------------------


def valuable_tree() -> Tree:
    tree = Tree.new(OBJECTIVE, "Tab 0 (current): root\n\n[1] RootWebArea 'root'", "http://x/")
    a = tree.add_child(0, action="click [1]", observation="page a", url="http://x/a", value=0.8)
    tree.add_child(a.id, action="click [2]", observation="page a1", url="http://x/a1", value=0.95)
    tree.add_child(a.id, action="click [3]", observation="page a2", url="http://x/a2", value=0.2)
    tree.add_child(0, action="click [4]", observation="page b", url="http://x/b", value=0.75)
    c = tree.add_child(0, action="click [5]", observation="page c", url="http://x/c", value=0.3)
    tree.add_child(c.id, action="click [6]", observation="page c1", url="http://x/c1", value=0.7)
    tree.add_child(0, action="click [7]", value=0.99, terminal=True, terminal_reason="failed", reason="x")
    return tree


def test_valuable_dfs_finds_the_deepest_valuable_node_of_each_branch_and_traces_it_to_the_root():
    tree = valuable_tree()
    found = valuable_trajectories(tree, threshold=0.7)
    assert [t.node_path for t in found] == [[0, 1, 2], [0, 4], [0, 5, 6]]
    first = found[0]
    assert [s.action for s in first.steps] == ["click [1]", "click [2]"]
    assert [s.node_id for s in first.steps] == [0, 1]
    assert first.steps[1].observation == "page a" and first.steps[1].url == "http://x/a"
    assert first.steps[1].history == tree.history(1) and first.value == 0.95
    assert [t.node_path for t in valuable_trajectories(tree, threshold=0.9)] == [[0, 1, 2]]
    assert valuable_trajectories(tree, threshold=1.0) == []


def test_failed_siblings_are_scored_non_stop_nodes_below_the_thresholds():
    tree = Tree.new(OBJECTIVE, "root", "")
    cfg = ExtractionConfig.of(JobSpec(trajectory_threshold=0.7, failure_threshold=0.5))
    low = tree.add_child(0, action="click [1]", observation="p", reward_value=0.25, value=0.25)
    mid = tree.add_child(0, action="click [2]", observation="p", reward_value=0.5, value=0.6)
    dead = tree.add_child(
        0,
        action="click [3]",
        observation="p",
        reward_value=0.5,
        value=0.6,
        unexpandable_reason="no valid candidates",
    )
    deep = tree.add_child(
        0,
        action="click [4]",
        observation="p",
        reward_value=0.5,
        value=0.6,
        terminal=True,
        terminal_reason=TerminalReason.MAX_DEPTH.value,
    )
    stop = tree.add_child(
        0,
        action="stop [N/A]",
        observation="p",
        reward_value=0.0,
        value=0.0,
        terminal=True,
        terminal_reason=TerminalReason.STOP.value,
    )
    broken = tree.add_child(0, action="click [5]", terminal=True, terminal_reason="failed", reason="x")
    assert [is_failed(n, cfg) for n in (low, mid, dead, deep, stop, broken)] == [
        True,
        False,
        True,
        True,
        False,
        False,
    ]


# --- rollback trajectories ----------------------------------------------------------------------


def test_rollback_trajectories_from_a_real_search(site, searched):
    reflector = FakeRecordingReflector()
    result = run(extract(searched, ExtractionConfig.of(JobSpec()), reflector))
    tree = result.pruned.tree
    assert not result.errors and result.usage.calls == len(reflector.requests)
    valuable_paths = [[key(site, tree[n]) for n in t.node_path] for t in result.valuable]
    assert sorted(valuable_paths) == [
        ["dashboard", "product", "product_sales", "product_reports"],
        ["dashboard", "sales_menu", "product", "product_sales", "product_reports"],
    ]
    # each failed sibling S of a valuable step C, as (page of S, page of C)
    pairs = Counter(
        (key(site, tree[t.failed_node]), key(site, tree[t.node_path[t.node_path.index(t.failed_node) + 2]]))
        for t in result.rollback
    )
    assert pairs == Counter(
        {
            ("product_418", "product_sales"): 2,
            ("product_237", "product_reports"): 2,
            ("orders", "product"): 1,
        }
    )
    assert len(reflector.requests) == len({t.failed_node for t in result.rollback})  # one reflection per S

    for traj in result.rollback:
        s = tree[traj.failed_node]
        p = tree[s.parent_id]
        i = traj.node_path.index(s.id)
        assert traj.node_path[i - 1] == p.id and traj.node_path[i + 1] == p.id
        go_back, back_at_p, *rest = traj.steps
        # at S: the failed action is the last step of the history, the answer is the reflection + go_back
        assert (
            go_back.node_id == s.id and go_back.observation == s.observation and go_back.action == "go_back"
        )
        assert go_back.history[:-1] == tree.history(p.id)
        assert go_back.history[-1].action == s.action and go_back.history[-1].observation == p.observation
        assert go_back.reasoning == traj.reflection and "bestseller report" in traj.reflection
        # back at P: the detour is in the history, the valuable action C comes next
        c = tree[traj.node_path[i + 2]]
        assert (
            back_at_p.node_id == p.id
            and back_at_p.observation == p.observation
            and back_at_p.action == c.action
        )
        assert [h.action for h in back_at_p.history[-2:]] == [s.action, "go_back"]
        assert back_at_p.history[-1].observation == s.observation
        # then the valuable continuation to the target
        assert [st.action for st in rest] == [tree[n].action for n in traj.node_path[i + 3 :]]
        assert all(st.history[: len(back_at_p.history)] == back_at_p.history for st in rest)
        assert traj.value == tree[traj.node_path[-1]].value == 1.0

    req = next(r for r in reflector.requests if r.failed_action.startswith("type"))
    s = next(n for n in tree if n.action == req.failed_action and n.observation == req.failed_observation)
    assert req.parent_observation == tree[s.parent_id].observation and req.trajectory == tree.history(
        s.parent_id
    )


def test_a_failing_reflection_drops_only_its_rollbacks_and_is_reported(site, searched):
    class FakeFlakyJudge(FakeRecordingReflector):
        async def reflect(self, req):
            if req.failed_action.startswith("type"):
                raise RuntimeError("judge unavailable")
            return await super().reflect(req)

    result = run(extract(searched, ExtractionConfig.of(JobSpec()), FakeFlakyJudge()))
    assert len(result.errors) == 2 and all("judge unavailable" in e for e in result.errors)
    assert result.rollback and all(
        not result.pruned.tree[t.failed_node].action.startswith("type") for t in result.rollback
    )
    assert len(result.valuable) == 2


def test_a_tree_without_anything_valuable_gives_no_trajectories():
    tree = Tree.new(OBJECTIVE, "root page", "http://x/")
    tree.add_child(0, action="click [1]", observation="p", reward_value=0.0, value=0.0)
    result = run(extract(tree, ExtractionConfig.of(JobSpec()), FakeRecordingReflector()))
    assert result.valuable == [] and result.rollback == [] and not result.errors
    assert list(sft_records(trajectory_rows(OBJECTIVE, result.trajectories))) == []


def test_without_a_reflector_there_are_no_rollbacks(searched):
    result = run(extract(searched))
    assert result.rollback == [] and len(result.valuable) == 2 and not result.errors


# --- export -------------------------------------------------------------------------------------


def test_jsonl_records_are_the_policy_prompt_and_the_paper_answer(site, searched):
    result = run(extract(searched, ExtractionConfig.of(JobSpec()), FakeRecordingReflector()))
    rows = trajectory_rows(OBJECTIVE, result.trajectories)
    records = list(sft_records(rows, job_id="job-1", task_id="7"))
    assert len(records) == sum(len(t.steps) for t in result.trajectories)
    lines = "".join(jsonl_line(r) for r in records).splitlines()
    parsed = [json.loads(line) for line in lines]
    for record in parsed:
        validate_record(record)
    steps = [s for t in result.trajectories for s in t.steps]
    for record, step in zip(parsed, steps, strict=True):
        assert [m["role"] for m in record["messages"]] == ["system", "user", "assistant"]
        assert record["messages"][:2] == policy_messages(OBJECTIVE, step.observation, step.url, step.history)
        assert record["messages"][2]["content"] == policy_reply(step.reasoning, step.action)
        assert record["messages"][2]["content"].startswith("Let's think step-by-step. ")
        assert record["messages"][2]["content"].endswith(
            f"In summary, the next action I will perform is ```{step.action}```"
        )
        assert record["job_id"] == "job-1" and record["task_id"] == "7" and record["action"] == step.action
    kinds = Counter(r["kind"] for r in parsed)
    assert kinds["valuable"] == 7 and kinds["rollback"] > 0
    go_backs = [r for r in parsed if r["action"] == "go_back"]
    assert len(go_backs) == len(result.rollback)
    assert all("bestseller report" in r["messages"][2]["content"] for r in go_backs)


def test_records_render_through_a_real_chat_template(site, searched):
    from transformers import AutoTokenizer

    from tests.helpers.models import tiny_qwen2_checkpoint

    tokenizer = AutoTokenizer.from_pretrained(tiny_qwen2_checkpoint())
    result = run(extract(searched))
    record = next(sft_records(trajectory_rows(OBJECTIVE, result.valuable)))
    text = tokenizer.apply_chat_template(record["messages"], tokenize=False)
    contents = [m["content"] for m in record["messages"]]
    positions = [text.index(c) for c in contents]
    assert positions == sorted(positions) and text.count("<|im_start|>assistant") == 1


def test_validate_record_rejects_what_sft_loaders_would_choke_on():
    good = {"messages": [{"role": r, "content": "x"} for r in ("system", "user", "assistant")]}
    validate_record(good)
    bad = [
        {},
        {"messages": good["messages"][:2]},
        {"messages": [*good["messages"][:2], {"role": "assistant", "content": " "}]},
        {"messages": [good["messages"][1], good["messages"][0], good["messages"][2]]},
        {"messages": [*good["messages"][:2], {"role": "assistant", "content": "x", "name": "a"}]},
    ]
    for record in bad:
        with pytest.raises(ValueError):
            validate_record(record)
