"""A step that several trajectories of one tree share is one SFT sample, not several.

Two valuable targets below one node give two trajectories whose first steps are the same chat;
a failed sibling beside two valuable children gives the same go_back turn twice. Both the pure
export (``sft_records``) and the REST export (``JobService.export_lines``, over real Postgres)
send each distinct chat of a job once; the stored trajectories stay whole.
"""

from __future__ import annotations

import asyncio
import json
from collections import Counter

import pytest

from common.db import session_factory, transaction
from common.db.session import make_engine
from common.job_spec import JobSpec
from common.llm.scripted import ScriptedBackend
from common.settings import RewardSettings, Settings
from services.reward.role import Reward
from services.search.jobs import Job, JobService, Trajectory
from services.search.mcts import Tree
from services.search.trajectories import ExportStats, ExtractionConfig, extract, sft_records, trajectory_rows
from tests.search_service.databases import create_database, drop_database

OBJECTIVE = "Find the reviews of the blue kettle"
HOME = "Tab 0 (current): Home\n\n[1] RootWebArea 'Home'\n\t[2] searchbox 'Search'"
RESULTS = "Tab 0 (current): Results\n\n[10] RootWebArea 'Results'\n\t[11] link 'Blue kettle'"
KETTLE = "Tab 0 (current): Kettle\n\n[20] RootWebArea 'Kettle'\n\t[21] link 'Reviews'\n\t[22] link 'Q&A'"
ORDERS = "Tab 0 (current): Orders\n\n[30] RootWebArea 'Orders'"


def reflection_reply(messages, *, n, seed, temperature):
    return [
        "Let's think step-by-step. The orders page has no reviews. "
        "In summary, the next action I will perform is ```go_back```"
    ] * n


def shared_prefix_tree() -> Tree:
    """root -> results -> kettle, whose two children are both valuable (two targets); beside
    kettle a failed sibling (orders) that navigated away."""
    tree = Tree.new(OBJECTIVE, HOME, "http://shop.test/")
    results = tree.add_child(
        0,
        action="type [2] [kettle] [1]",
        reasoning="Search.",
        observation=RESULTS,
        url="http://shop.test/search?q=kettle",
        reward_value=0.75,
        value=0.9,
    )
    kettle = tree.add_child(
        results.id,
        action="click [11]",
        reasoning="Open it.",
        observation=KETTLE,
        url="http://shop.test/kettle",
        reward_value=0.75,
        value=0.95,
    )
    tree.add_child(
        results.id,
        action="click [10]",
        reasoning="Orders?",
        observation=ORDERS,
        url="http://shop.test/orders",
        reward_value=0.0,
        value=0.0,
    )
    for action, url in (("click [21]", "reviews"), ("click [22]", "qa")):
        tree.add_child(
            kettle.id,
            action=action,
            reasoning="Here.",
            observation=KETTLE + "\n\t[23] heading 'X'",
            url=f"http://shop.test/kettle/{url}",
            reward_value=1.0,
            value=1.0,
        )
    return tree


def judge() -> Reward:
    """The real reward role writing reflections, on a scripted backend."""
    return Reward(ScriptedBackend(reflection_reply), RewardSettings())


def extracted(tree: Tree):
    return asyncio.run(extract(tree, ExtractionConfig.of(JobSpec()), judge()))


def test_sft_records_send_a_shared_step_once():
    result = extracted(shared_prefix_tree())
    assert len(result.valuable) == 2 and len(result.rollback) == 1
    steps = sum(len(t.steps) for t in result.trajectories)
    records = list(sft_records(trajectory_rows(OBJECTIVE, result.trajectories), job_id="j"))
    chats = Counter(json.dumps(r["messages"]) for r in records)
    assert max(chats.values()) == 1
    # the two valuable paths share root->results and results->kettle: two repeats dropped
    assert len(records) == steps - 2
    assert [(r["trajectory_index"], r["step_index"]) for r in records if r["kind"] == "valuable"] == [
        (0, 0),
        (0, 1),
        (0, 2),
        (1, 2),
    ]


@pytest.fixture
def sessions():
    url = create_database()
    engine = make_engine(url)
    try:
        yield session_factory(engine)
    finally:
        engine.dispose()
        drop_database(url)


def test_the_rest_export_sends_a_shared_step_once_per_job(sessions):
    rows = trajectory_rows(OBJECTIVE, extracted(shared_prefix_tree()).trajectories)  # what a job stores
    assert sum(len(r["messages"]) for r in rows) == 9
    with transaction(sessions) as session:
        jobs = [Job(objective=OBJECTIVE, start_observation=HOME, task_id=f"t{i}") for i in range(2)]
        session.add_all(jobs)
        session.flush()
        for job in jobs:
            session.add_all(Trajectory(job_id=job.id, **row) for row in rows)
        ids = [job.id for job in jobs]
    service = JobService(sessions, Settings(_env_file=None), enqueue=lambda *_: None)
    # the trajectories end in clicks (no policy was asked for a closing stop): left out by default
    stats = ExportStats()
    assert list(service.export_lines(job_id=ids[0], stats=stats)) == [] and stats.unfinished == 3
    one = [json.loads(line) for line in service.export_lines(job_id=ids[0], unfinished=True)]
    assert len(one) == 7 and len({json.dumps(r["messages"]) for r in one}) == 7
    everything = [json.loads(line) for line in service.export_lines(unfinished=True)]
    assert Counter(r["job_id"] for r in everything) == {ids[0]: 7, ids[1]: 7}  # per job, not across
    assert len(service.trajectories(ids[0]).items[1].steps) == 3  # the stored trajectory is whole
