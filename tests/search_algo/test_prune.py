"""After pruning, every moved action must name an element of the page its sample shows.

A world model numbers each predicted page afresh, so two redundant siblings (near-equal search
queries, their pages alike but for the ids) carry children whose ids belong to their own page.
Merged under the kept sibling, those actions are re-pointed at the same element there, or the
pair is not merged when the kept page lacks the element.
"""

from __future__ import annotations

import asyncio
import re

from common.actions import parse_action
from common.observation import parse_observation
from services.search.mcts import Tree
from services.search.trajectories import prune, valuable_trajectories

from .site import OBJECTIVE


def renumber(page: str, offset: int = 1000) -> str:
    return re.sub(r"\[(\d+)\]", lambda m: f"[{int(m.group(1)) + offset}]", page)


def element(page: str, element_id: str) -> tuple[str, str] | None:
    found = [e for e in parse_observation(page).elements if e.id == element_id]
    return (found[0].role, found[0].name) if found else None


def merge_tree(site, kept_page: str) -> Tree:
    """Root -> a ("yoga strap", renumbered page, more valuable) and b ("Yoga strap!", the page as
    given), b's child clicking REPORTS [1330] on b's page."""
    page = site.pages["product"].observation
    tree = Tree.new(OBJECTIVE, site.root.observation, site.root.url)
    tree.add_child(0, action="type [2255] [yoga strap] [1]", observation=kept_page, value=0.9, visits=3)
    b = tree.add_child(0, action="type [2255] [Yoga strap!] [1]", observation=page, value=0.5, visits=1)
    tree.add_child(
        b.id,
        action="click [1330]",
        reasoning="Not SALES [1310]: the REPORTS menu [1330] holds the bestseller report.",
        observation=site.pages["product_reports"].observation,
        value=0.95,
    )
    return tree


def test_a_moved_action_is_re_pointed_at_the_same_element_of_the_kept_page(site):
    kept_page = renumber(site.pages["product"].observation)
    tree = merge_tree(site, kept_page)
    result = asyncio.run(prune(tree))
    assert result.merged == {2: 1}
    moved = result.tree[3]
    assert moved.parent_id == 1 and moved.action == "click [2330]"
    assert moved.reasoning == "Not SALES [2310]: the REPORTS menu [2330] holds the bestseller report."
    assert tree[3].action == "click [1330]"  # the stored tree keeps what the search did
    [traj] = valuable_trajectories(result.tree, 0.7)
    last = traj.steps[-1]
    assert last.observation == kept_page
    assert element(last.observation, parse_action(last.action).element_id) == element(
        site.pages["product"].observation, "1330"
    )


def test_no_merge_when_the_kept_page_lacks_the_moved_action_element(site):
    page = site.pages["product"].observation
    kept_page = "\n".join(line for line in renumber(page).splitlines() if "REPORTS" not in line)
    tree = merge_tree(site, kept_page)
    result = asyncio.run(prune(tree))
    assert result.merged == {}
    assert result.tree[3].parent_id == 2 and result.tree[3].action == "click [1330]"


def test_a_repeated_action_merged_into_its_parent_is_re_pointed_too(site):
    page = site.pages["product"].observation
    tree = Tree.new(OBJECTIVE, site.root.observation, site.root.url)
    p = tree.add_child(0, action="click [12]", observation=page, value=0.5)
    repeat = tree.add_child(p.id, action="click [12]", observation=renumber(page), value=0.5)
    tree.add_child(
        repeat.id,
        action="click [2330]",
        observation=site.pages["product_reports"].observation,
        value=0.9,
    )
    result = asyncio.run(prune(tree))
    assert result.merged == {repeat.id: p.id}
    assert result.tree[3].parent_id == p.id and result.tree[3].action == "click [1330]"


def test_the_same_id_naming_another_element_on_the_next_page_is_no_repeat():
    home = "Tab 0 (current): Home\n\n[1] RootWebArea 'Home'\n\t[12] link 'SALES'"
    sales = "Tab 0 (current): Sales\n\n[1] RootWebArea 'Sales'\n\t[12] button 'Delete all orders'"
    tree = Tree.new(OBJECTIVE, home, "http://x/")
    p = tree.add_child(0, action="click [12]", observation=sales, url="http://x/sales", value=0.5)
    tree.add_child(p.id, action="click [12]", observation=home, url="http://x/deleted", value=0.1)
    result = asyncio.run(prune(tree))
    assert result.merged == {} and result.tree[2].parent_id == p.id
