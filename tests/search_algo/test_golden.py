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
from services.search.mcts import Tree, search
from services.world_model.role import WorldModel

from .golden import canonical, load_golden
from .site import mcts_config


def example_search(**knobs):
    site = load_site()
    page = site.page(site.task.start_url)
    roles = {
        "policy": Policy(ScriptedBackend(replies.policy), PolicySettings()),
        "world_model": WorldModel(ScriptedBackend(replies.world_model), WorldModelSettings()),
        "reward": Reward(ScriptedBackend(replies.reward), RewardSettings()),
    }
    clients = {role: InProcessClient(obj) for role, obj in roles.items()}
    models = service_models(clients, CallLog(), knobs.pop("k", 3))
    cache = MemoryPageCache(world_model_id="scripted/example-site-world_model", job_id="golden")
    config = mcts_config(**knobs)
    tree = Tree.new(site.task.intent, page.text, site.task.start_url)
    return asyncio.run(search(tree, models, config, cache))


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
