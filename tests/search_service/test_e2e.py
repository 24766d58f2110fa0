"""End to end: REST API -> RabbitMQ -> a celery worker process -> three model services over HTTP,
with the tree in Postgres and the URL cache in Redis."""

from __future__ import annotations

import json

import redis
from sqlalchemy import func, select

from services.search.jobs import ModelCall, Node
from tests.search_algo.records import validate_record
from tests.search_service.harness import REDIS
from tests.search_service.scripted_site import GOAL_URL, OBJECTIVE, PRODUCT_URL, Script, Site


def test_rest_job_completes_with_tree_in_postgres_cache_hits_and_sft_export(make_stack, site: Site) -> None:
    stack = make_stack(Script(site))
    stack.start_worker()
    job = stack.submit(
        objective=OBJECTIVE,
        start_url=site.root_url,
        observation=site.root_page,
        iterations=10,
        seed=7,
        task_id="task-1",
    )
    assert job["status"] == "queued"

    done = stack.wait(job["id"])
    assert done["status"] == "succeeded", done
    assert done["stop_reason"] == "iterations"
    assert done["iterations"] == 10 and done["attempts"] == 1

    # The tree is in Postgres: the API's tree is the rows, node for node, and it is consistent.
    tree = stack.api.get(f"/v1/jobs/{job['id']}/tree").json()["nodes"]
    with stack.sessions() as s:
        rows = s.scalars(select(Node).where(Node.job_id == job["id"]).order_by(Node.node_index)).all()
    assert [(r.node_index, r.parent_index, r.action, r.visits) for r in rows] == [
        (n["id"], n["parent_id"], n["action"], n["visits"]) for n in tree
    ]
    assert done["nodes"] == len(rows) > 10
    assert rows[0].observation == site.root_page and rows[0].visits == 10
    children = {r.node_index: [c for c in rows if c.parent_index == r.node_index] for r in rows}
    for r in rows:
        counted = [c for c in children[r.node_index] if c.visits > 0 and c.terminal_reason != "failed"]
        if counted:  # backpropagation: the visit-weighted mean of the counted children
            mean = sum(c.visits * c.value for c in counted) / sum(c.visits for c in counted)
            assert abs(r.value - mean) < 1e-9
    # The goal (three steps deep) was found and every node shows a page of the site.
    assert any(r.url == GOAL_URL and r.terminal_reason == "goal" for r in rows)
    assert done["best_value"] == 1.0
    assert all(r.observation == site.pages[r.url] for r in rows if r.terminal_reason != "failed")

    # Two branches reached product 33: the second one was served from Redis.
    assert sum(1 for r in rows if r.url == PRODUCT_URL) >= 2
    progress = done["progress"]
    assert progress["cache_hits"] >= 1
    with stack.sessions() as s:
        wm_calls = s.scalar(
            select(func.count()).where(ModelCall.job_id == job["id"], ModelCall.role == "world_model")
        )
    assert progress["cache_hits"] + progress["cache_misses"] == wm_calls
    keys = list(redis.Redis.from_url(REDIS).scan_iter(match=f"{stack.settings.search.cache_namespace}:*"))
    assert len(keys) == progress["cache_misses"] + 1  # and the start page, stored before any prediction

    # Cost: every model call is accounted, and the totals add up.
    cost = done["cost"]
    assert cost["model_failures"] == 0
    assert cost["model_calls"] == sum(r["calls"] for r in cost["by_role"].values())
    roles = cost["by_role"].values()
    assert cost["total_tokens"] == sum(r["prompt_tokens"] + r["completion_tokens"] for r in roles)
    with stack.sessions() as s:  # extraction's closing-step calls come after the search's
        closing = s.scalar(
            select(func.count()).where(
                ModelCall.job_id == job["id"], ModelCall.role == "policy", ModelCall.iteration.is_(None)
            )
        )
    assert cost["by_role"]["policy"]["calls"] == 10 + closing

    # Trajectories: valuable ones end at a valuable node, rollback ones go back from a failed sibling.
    items = stack.api.get(f"/v1/jobs/{job['id']}/trajectories").json()["items"]
    kinds = {t["kind"] for t in items}
    assert kinds == {"valuable", "rollback"}
    by_index = {r.node_index: r for r in rows}
    for t in items:
        path = t["node_path"]
        assert path[0] == 0 and by_index[path[-1]].value >= 0.7
        if t["kind"] == "rollback":
            assert t["steps"][0]["action"] == "go_back"
        assert t["finished"] == t["steps"][-1]["action"].startswith("stop [")
    not_stopped = [
        t
        for t in items
        if t["kind"] == "valuable" and not (by_index[t["node_path"][-1]].action or "").startswith("stop")
    ]
    assert closing == len(not_stopped) > 0  # the policy was asked once on each such target
    assert done["progress"]["trajectories"] == len(items)

    # The SFT export: one valid system/user/assistant record per distinct trajectory step (a step
    # that trajectories share, e.g. a common prefix, goes out once).
    export = stack.api.get(f"/v1/jobs/{job['id']}/export.jsonl")
    assert export.status_code == 200 and export.headers["content-type"].startswith("application/jsonl")
    records = [json.loads(line) for line in export.text.splitlines()]
    chats = [json.dumps(r["messages"], sort_keys=True) for r in records]
    assert len(set(chats)) == len(chats)
    finished = [t for t in items if t["finished"]]  # the export leaves unfinished ones out
    assert set(chats) == {json.dumps(s["messages"], sort_keys=True) for t in finished for s in t["steps"]}
    for record in records:
        validate_record(record)
        assert record["job_id"] == job["id"] and record["task_id"] == "task-1"
        assert OBJECTIVE in record["messages"][1]["content"]
        assert record["action"] in record["messages"][2]["content"]
    everything = stack.api.get("/v1/export.jsonl", params={"kind": "valuable", "status": "succeeded"})
    assert [json.loads(line) for line in everything.text.splitlines()] == [
        r for r in records if r["kind"] == "valuable"
    ]
