"""The example task's search against its golden tree (``test_data/example_task_tree.json``)."""

from __future__ import annotations

import asyncio

from common.cache import MemoryPageCache
from common.llm.scripted import ScriptedBackend
from common.settings import PolicySettings, RewardSettings, WorldModelSettings
from example_site import load_site
from example_site import scripted as replies
from services.client import InProcessClient
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.adapters import CallLog, service_models
from services.search.mcts import search
from services.world_model.role import WorldModel

from .golden import canonical, load_golden
from .site import mcts_config


def example_search(url_first=False, log=None, **knobs):
    site = load_site()
    page = site.page(site.task.start_url)
    roles = {
        "policy": Policy(ScriptedBackend(replies.policy), PolicySettings()),
        "world_model": WorldModel(ScriptedBackend(replies.world_model), WorldModelSettings()),
        "reward": Reward(ScriptedBackend(replies.reward), RewardSettings()),
    }
    clients = {role: InProcessClient(obj) for role, obj in roles.items()}
    models = service_models(clients, log or CallLog(), url_first=url_first)
    cache = MemoryPageCache(world_model_id="scripted/example-site-world_model", job_id="golden")
    config = mcts_config(**knobs)
    return asyncio.run(search(site.task.intent, page.text, site.task.start_url, models, config, cache))


def test_the_example_task_at_seed_0_builds_the_golden_tree():
    golden = load_golden()
    knobs = {k: golden["settings"][k] for k in ("iterations", "seed", "k", "parallel")}
    result = example_search(**knobs)
    assert canonical([n.to_dict() for n in result.tree]) == golden["nodes"]


def test_another_seed_builds_another_tree():
    golden = load_golden()
    result = example_search(iterations=golden["settings"]["iterations"], seed=1)
    assert canonical([n.to_dict() for n in result.tree]) != golden["nodes"]


def test_w_leaves_in_flight_build_another_tree_the_same_every_time_and_still_answer():
    golden = load_golden()
    knobs = {"iterations": golden["settings"]["iterations"], "seed": 0, "parallel": 4}
    first, second = example_search(**knobs), example_search(**knobs)
    assert canonical([n.to_dict() for n in first.tree]) == canonical([n.to_dict() for n in second.tree])
    assert canonical([n.to_dict() for n in first.tree]) != golden["nodes"]
    answer = f"stop [{load_site().task.answer}]"
    assert any(n.action == answer and n.terminal_reason == "goal" for n in first.tree)
    assert len(first.reports) < golden["settings"]["iterations"]


def test_url_first_builds_the_golden_tree_and_generates_only_the_pages_the_cache_misses():
    golden = load_golden()
    knobs = {k: golden["settings"][k] for k in ("iterations", "seed", "k", "parallel")}
    one_log, two_log = CallLog(), CallLog()
    example_search(False, one_log, **dict(knobs))
    two = example_search(True, two_log, **dict(knobs))
    assert canonical([n.to_dict() for n in two.tree]) == golden["nodes"]

    def by_phase(log: CallLog) -> dict[str, tuple[int, int]]:
        calls = [c for c in log.drain() if c.role == "world_model"]
        return {p: (len(cs), sum(c.completion_tokens for c in cs)) for p in {c.phase for c in calls}
                for cs in [[c for c in calls if c.phase == p]]}  # fmt: skip

    one, url_first = by_phase(one_log), by_phase(two_log)
    (pages, page_tokens), saved = one["full"], two.progress.cache_saved
    assert set(url_first) == {"url", "page"} and url_first["url"][0] == pages  # every URL asked first
    # the misses only (a hit that remains: two links of one page to one URL, both generated)
    assert url_first["page"][0] == pages - saved and saved >= two.progress.cache_hits - 1
    hit_rate = saved / pages
    tokens_saved = 1 - (url_first["url"][1] + url_first["page"][1]) / page_tokens
    # the hits saved their pages; the short URL replies of every prediction are what remains
    assert hit_rate > 0.5 and hit_rate - 0.1 <= tokens_saved < hit_rate
