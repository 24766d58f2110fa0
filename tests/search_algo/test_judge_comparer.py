"""Redundancy pruning as the paper does it: a judge model decides whether two siblings repeat
one another (the reward service's ``compare`` verb, its own versioned prompt).

The paper's example pair, "type [1201] [bus stop near CMU] [1]" and "type [1201] [bus stop near
Carnegie Mellon University] [1]", is merged by the real reward role over a scripted judge (it
knows that CMU is Carnegie Mellon University, which no text similarity does) and kept apart by
the offline text heuristic. The judge reads the prompt the role builds and answers in its format,
so the prompt, the parser and the adapter are the ones a real judge would meet.
"""

from __future__ import annotations

import asyncio
import re

import pytest

from common.llm.scripted import ScriptedBackend
from common.prompts import COMPARE, PROMPT_VERSIONS, CompareParseError, compare_messages, parse_compare
from common.schemas import ComparedAction, CompareRequest
from common.settings import RewardSettings
from services.client import InProcessClient
from services.reward.role import Reward
from services.search.adapters import CallLog, ServiceComparer
from services.search.mcts import Tree
from services.search.trajectories import ActionView, JudgeComparer, TextSimilarityComparer, prune

OBJECTIVE = "Find the bus stop nearest to Carnegie Mellon University"
MAP = "Tab 0 (current): OpenStreetMap\n\n[1] RootWebArea 'OpenStreetMap'\n\t[1201] searchbox 'Search'"
CMU = "bus stop near CMU"
CARNEGIE = "bus stop near Carnegie Mellon University"
ALIASES = {"cmu": "carnegie mellon university"}


def results(query: str, first_id: int) -> str:
    """The world model's page for a search: the same results, numbered afresh."""
    return (
        f"Tab 0 (current): {query} | OpenStreetMap\n\n[{first_id}] RootWebArea 'Search results'\n"
        f"\t[{first_id + 1}] link 'Forbes Ave opp Morewood Ave (bus stop)'\n"
        f"\t[{first_id + 2}] link 'Fifth Ave at Craig St (bus stop)'"
    )


def scripted_judge(messages, *, n, seed, temperature):
    """A judge that reads the compare prompt: redundant when both actions type into one field and
    the texts are the same once known abbreviations are spelled out."""
    assert messages[0]["content"] == COMPARE.system
    user = messages[1]["content"]
    a = re.search(r"ACTION A:\ntype \[(\d+)\] \[(.*?)\]", user)
    b = re.search(r"ACTION B:\ntype \[(\d+)\] \[(.*?)\]", user)

    def spelled(text: str) -> str:
        return " ".join(ALIASES.get(w, w) for w in text.casefold().split())

    same = bool(a and b and a[1] == b[1] and spelled(a[2]) == spelled(b[2]))
    answer = "yes" if same else "no"
    return [
        f"Reason: {'Both search for the same place.' if same else 'They differ.'}\nRedundant: {answer}"
    ] * n


def paper_pair_tree() -> Tree:
    """Root (the map) -> the two searches of the paper's example, each with a child."""
    tree = Tree.new(OBJECTIVE, MAP, "http://osm.test/")
    cmu = tree.add_child(
        0, action=f"type [1201] [{CMU}] [1]", observation=results(CMU, 10), value=0.8, visits=3
    )
    carnegie = tree.add_child(
        0, action=f"type [1201] [{CARNEGIE}] [1]", observation=results(CARNEGIE, 20), value=0.6, visits=1
    )
    tree.add_child(carnegie.id, action="click [21]", reasoning="Forbes Ave [21] is nearest.", value=0.9)
    tree.add_child(0, action="type [1201] [pizza near CMU] [1]", observation=results("pizza", 30), value=0.3)
    assert cmu.id == 1
    return tree


def judge_comparer(log: CallLog | None = None) -> JudgeComparer:
    """The production path: the reward role in process, reached through the search's adapter."""
    role = Reward(ScriptedBackend(scripted_judge), RewardSettings())
    ask = ServiceComparer(InProcessClient(role), log or CallLog()).compare
    return JudgeComparer(ask, OBJECTIVE, seed=0)


def test_the_judge_merges_the_papers_pair_and_the_heuristic_does_not() -> None:
    tree = paper_pair_tree()
    heuristic = asyncio.run(prune(tree, TextSimilarityComparer()))
    assert heuristic.merged == {}

    log = CallLog()
    comparer = judge_comparer(log)
    judged = asyncio.run(prune(tree, comparer))
    assert judged.merged == {2: 1}  # the less valuable search went into the more valuable one
    moved = judged.tree[3]
    assert moved.parent_id == 1 and moved.action == "click [11]"  # re-pointed at the kept page's link
    assert 4 in judged.tree.nodes  # "pizza near CMU" is another search: kept
    calls = log.drain()
    assert comparer.calls == len(calls) >= 2 and {c.role for c in calls} == {"compare"}
    assert all(c.outcome == "ok" for c in calls)


def test_each_pair_is_judged_once_whatever_the_order() -> None:
    comparer = judge_comparer()
    page = dict(page=MAP)
    a = ActionView(f"type [1201] [{CMU}] [1]", results(CMU, 10), **page)
    b = ActionView(f"type [1201] [{CARNEGIE}] [1]", results(CARNEGIE, 20), **page)
    assert asyncio.run(comparer.redundant(a, b)) and asyncio.run(comparer.redundant(b, a))
    assert comparer.calls == 1


def test_a_failed_judgement_keeps_both_nodes_and_is_counted() -> None:
    def broken(messages, *, n, seed, temperature):
        return ["I cannot decide."] * n

    role = Reward(ScriptedBackend(broken), RewardSettings(retries=1))
    log = CallLog()
    comparer = JudgeComparer(ServiceComparer(InProcessClient(role), log).compare, OBJECTIVE)
    result = asyncio.run(prune(paper_pair_tree(), comparer))
    assert result.merged == {}
    assert comparer.errors and "no parsable redundancy answer" in comparer.errors[0]
    assert [c.outcome for c in log.drain()][:1] == ["malformed"]


def test_the_compare_prompt_is_versioned_and_shows_both_actions_and_their_pages() -> None:
    assert PROMPT_VERSIONS["compare"] == COMPARE.version and COMPARE.version.startswith("v1-")
    messages = compare_messages(
        OBJECTIVE, MAP, "http://osm.test/", "click [1]", "page A", "", "click [2]", "", ""
    )
    user = messages[1]["content"]
    assert "ACTION A:\nclick [1]\nNEXT WEB PAGE AFTER ACTION A:\npage A" in user
    assert "NEXT WEB PAGE AFTER ACTION B:\n(not predicted)" in user and "URL: http://osm.test/" in user


@pytest.mark.parametrize(
    ("reply", "expected"),
    [
        ("Reason: same search.\nRedundant: yes", (True, "same search.")),
        ("**Reason:** they differ\n**Redundant:** No", (False, "they differ")),
        ("Redundant: TRUE", (True, "")),
    ],
)
def test_the_judges_reply_is_read_leniently(reply: str, expected: tuple[bool, str]) -> None:
    assert parse_compare(reply) == expected


@pytest.mark.parametrize(
    "reply", ["Reason: hard to say.", "Redundant: yes\nRedundant: no", "Redundant: maybe"]
)
def test_a_reply_without_one_answer_is_an_error(reply: str) -> None:
    with pytest.raises(CompareParseError):
        parse_compare(reply)


def test_the_compare_request_is_validated() -> None:
    with pytest.raises(ValueError):
        CompareRequest(a=ComparedAction(action=""), b=ComparedAction(action="click [1]"))
