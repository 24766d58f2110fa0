"""A rollback's go_back at S must land on P, as WebArena's browser-history go_back does.

A failed sibling that changed P's page in place (scroll, text typed without Enter, a menu opened
on the same URL), went back itself, or switched tabs leaves no history entry for P: going back
from there leaves P's site, so a sample "on S: go_back; then on P: do C" would teach the wrong
effect of go_back.
"""

from __future__ import annotations

import asyncio

from common.job_spec import JobSpec
from common.llm.scripted import ScriptedBackend
from common.settings import RewardSettings
from services.reward.role import Reward
from services.search.mcts import Tree
from services.search.trajectories import ExtractionConfig, extract

OBJECTIVE = "Open the reviews of the blue kettle"
PAGE_P = "\n".join(
    [
        "Tab 0 (current): Results",
        "",
        "[1] RootWebArea 'Results'",
        "\t[2] link 'Blue kettle'",
        "\t[3] searchbox 'Search'",
    ]
)


def reflection_reply(messages, *, n, seed, temperature):
    return [
        "Let's think step-by-step. This page does not lead to the reviews, so I should return. "
        "In summary, the next action I will perform is ```go_back```"
    ] * n


def judge() -> Reward:
    return Reward(ScriptedBackend(reflection_reply), RewardSettings())


def tree_with_siblings(root_url: str, p_url: str, other_url: str) -> tuple[Tree, dict[str, int]]:
    """root -> P -> C (the goal) and P's low-valued siblings of C, one of each kind."""
    tree = Tree.new(OBJECTIVE, "Tab 0 (current): Home\n\n[9] RootWebArea 'Home'", root_url)
    p = tree.add_child(
        0,
        action="type [9] [kettle] [1]",
        observation=PAGE_P,
        url=p_url,
        reward_value=0.75,
        value=0.8,
        expanded=True,
    )
    ids = {"p": p.id}
    kettle, orders = (other_url + "kettle", other_url + "orders") if other_url else ("", "")
    siblings = {
        "goal": ("click [2]", "Tab 0 (current): Kettle\n\n[20] RootWebArea 'Kettle'", kettle, 1.0),
        "scroll": ("scroll [down]", PAGE_P + "\n\t[4] link 'More'", p_url, 0.0),
        "typed": ("type [3] [teapot] [0]", PAGE_P.replace("'Search'", "'Search' focused: True"), p_url, 0.0),
        "back": ("go_back", "Tab 0 (current): Home\n\n[9] RootWebArea 'Home'", root_url, 0.0),
        "away": ("click [1]", "Tab 0 (current): Orders\n\n[30] RootWebArea 'Orders'", orders, 0.0),
    }
    for name, (action, page, url, value) in siblings.items():
        node = tree.add_child(p.id, action=action, observation=page, url=url, reward_value=value, value=value)
        ids[name] = node.id
    return tree, ids


def rollback_sources(tree: Tree) -> set[int]:
    result = asyncio.run(extract(tree, ExtractionConfig.of(JobSpec()), judge()))
    assert not result.errors
    return {t.failed_node for t in result.rollback}


def test_only_a_navigation_away_from_p_gives_a_rollback():
    tree, ids = tree_with_siblings(
        "http://shop.test/", "http://shop.test/search?q=kettle", "http://shop.test/"
    )
    assert rollback_sources(tree) == {ids["away"]}


def test_a_derived_in_place_url_counts_as_the_same_page():
    tree, ids = tree_with_siblings(
        "http://shop.test/", "http://shop.test/search?q=kettle", "http://shop.test/"
    )
    menu = tree.add_child(
        ids["p"],
        action="click [3]",
        observation=PAGE_P + "\n\t[5] menu 'Filters'",
        url="http://shop.test/search?q=kettle#ws-0a1b2c3d",
        reward_value=0.0,
        value=0.0,
    )
    assert menu.id not in rollback_sources(tree)


def test_without_urls_the_action_kind_decides():
    tree, ids = tree_with_siblings("", "", "")
    assert rollback_sources(tree) == {ids["away"]}


def test_a_sibling_that_reached_the_state_of_c_gives_no_rollback_beside_c():
    tree, ids = tree_with_siblings(
        "http://shop.test/", "http://shop.test/search?q=kettle", "http://shop.test/"
    )
    goal = tree[ids["goal"]]
    # another link to the same product: the same URL (its query order aside), scored low
    twin = tree.add_child(
        ids["p"],
        action="type [3] [blue kettle] [1]",
        observation=goal.observation,
        url=goal.url + "?",
        reward_value=0.0,
        value=0.0,
    )
    sources = rollback_sources(tree)
    assert twin.id not in sources and ids["away"] in sources
