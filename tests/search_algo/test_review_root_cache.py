"""Review: a branch that comes back to the start URL sees the real start page, not an imagined one.

The URL cache exists so that every branch reaching a URL sees one state (paper 3.2). The start
page is the one state the search knows for certain, yet it only entered the cache if the world
model happened to predict it first; a ``go_back`` from a depth-1 page then got whatever the
world model imagined for the start URL.
"""

from __future__ import annotations

import asyncio
import re

from services.search.mcts import Tree, search

from .site import OBJECTIVE, Edge, Site, mcts_config, page_cache, scripted_models


def test_a_go_back_to_the_start_url_gets_the_real_start_page(site):
    imagined = re.sub(r"\[(\d+)\]", lambda m: f"[{int(m.group(1)) + 500}]", site.root.observation)
    edges = dict(site.edges)
    edges["product"] = [*site.edges["product"], Edge("go_back", "dashboard", "Back to the start.", imagined)]
    here = Site(site.pages, edges)
    result = asyncio.run(
        search(
            Tree.new(OBJECTIVE, here.root.observation, here.root.url),
            scripted_models(here),
            mcts_config(iterations=6, seed=0),
            page_cache(),
        )
    )
    backs = [n for n in result.tree if n.action == "go_back"]
    assert backs, "the search never expanded the product page"
    assert all(n.url == here.root.url and n.observation == here.root.observation for n in backs)
    assert sum(r.cache_hits for r in result.reports) >= len(backs)
