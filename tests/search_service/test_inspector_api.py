"""The inspector's read endpoints against the tables a real run of the example task wrote (Postgres).

The job runs through the real runner over the example site's scripted roles and an in-memory page
cache, so every field the page shows (values, page-cache origins, model calls per node, the diff
against the parent's page, the best trajectory) comes from a real search, and each is checked
against the REST API's own answers or the tables.
"""

from __future__ import annotations

import asyncio
import html
import json
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from common.db import make_engine, session_factory
from common.llm.scripted import ScriptedBackend
from common.observation import diff_observations
from common.settings import Settings
from example_site import load_site, scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.api import create_app
from services.search.environment import local_environment
from services.search.jobs import JobService, ModelCall
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel
from tests.search_service.databases import create_database, drop_database

TOKEN = "inspector-secret"
ITERATIONS = 24


@dataclass
class Ran:
    client: TestClient
    job_id: str
    sessions: sessionmaker[Session]


@pytest.fixture(scope="module")
def ran() -> Iterator[Ran]:
    url = create_database()
    engine = make_engine(url)
    try:
        sessions = session_factory(engine)
        settings = Settings(_env_file=None, database_url=url, search={"auth_token": TOKEN})
        service = JobService(sessions, settings, enqueue=lambda *_: None)
        site = load_site()
        job = service.submit(
            JobCreate(
                objective=site.task.intent,
                start_url=site.task.start_url,
                observation=site.page(site.task.start_url).text,
                iterations=ITERATIONS,
            )
        )
        env = local_environment(
            settings,
            sessions,
            policy=Policy(ScriptedBackend(scripted.policy), settings.policy),
            world_model=WorldModel(ScriptedBackend(scripted.world_model), settings.world_model),
            reward=Reward(ScriptedBackend(scripted.reward), settings.reward),
        )
        assert asyncio.run(run_job(job.id, env)).status == "succeeded"
        app = create_app(settings, service=service)
        with TestClient(app, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
            yield Ran(client, job.id, sessions)
    finally:
        engine.dispose()
        drop_database(url)


def get(ran: Ran, path: str) -> dict:
    response = ran.client.get(path)
    assert response.status_code == 200, response.text
    return response.json()


def test_the_view_is_the_tree_without_its_pages_and_the_trajectories_as_node_paths(ran: Ran) -> None:
    view = get(ran, f"/v1/jobs/{ran.job_id}/inspector")
    tree = get(ran, f"/v1/jobs/{ran.job_id}/tree")["nodes"]
    assert view["job"] == get(ran, f"/v1/jobs/{ran.job_id}")
    assert len(view["nodes"]) == len(tree) == view["job"]["nodes"] > ITERATIONS
    for summary, node in zip(view["nodes"], tree, strict=True):
        assert "observation" not in summary and "reasoning" not in summary
        assert summary == {k: node[k] for k in summary}
    listed = get(ran, f"/v1/jobs/{ran.job_id}/trajectories")["items"]
    assert [(t["ordinal"], t["kind"], t["node_path"], t["value"]) for t in view["trajectories"]] == [
        (t["ordinal"], t["kind"], t["node_path"], t["value"]) for t in listed
    ]
    assert {t["kind"] for t in listed} == {"valuable", "rollback"}


def test_the_best_trajectory_is_the_most_valuable_then_shortest_valuable_one(ran: Ran) -> None:
    view = get(ran, f"/v1/jobs/{ran.job_id}/inspector")
    valuable = [t for t in view["trajectories"] if t["kind"] == "valuable"]
    top = max(t["value"] for t in valuable)
    shortest = min(len(t["node_path"]) for t in valuable if t["value"] == top)
    first = next(t for t in valuable if t["value"] == top and len(t["node_path"]) == shortest)
    assert view["best"] == {
        "source": "valuable",
        "ordinal": first["ordinal"],
        "node_path": first["node_path"],
        "value": top,
    }


def test_the_timeline_rises_to_the_jobs_best_value_over_every_node(ran: Ran) -> None:
    view = get(ran, f"/v1/jobs/{ran.job_id}/inspector")
    points = view["timeline"]
    assert points[0]["nodes"] == 1 and points[-1]["nodes"] == len(view["nodes"])
    assert points[-1]["best_value"] == view["job"]["best_value"] > 0
    assert all(a["best_value"] < b["best_value"] or b is points[-1] for a, b in pairwise(points))
    assert all(a["t_s"] <= b["t_s"] and a["nodes"] < b["nodes"] for a, b in pairwise(points))
    rewards = [n["reward_value"] for n in view["nodes"]]
    for p in points:  # each point is the best reward among the first `nodes` nodes
        assert p["best_value"] == max([r for r in rewards[: p["nodes"]] if r is not None], default=0.0)


def test_page_cache_origins_add_up_to_the_jobs_hits_and_misses(ran: Ran) -> None:
    view = get(ran, f"/v1/jobs/{ran.job_id}/inspector")
    origins = Counter(n["page_cache"] for n in view["nodes"])
    progress = view["job"]["progress"]
    assert origins["hit"] == progress["cache_hits"] > 0
    assert origins["miss"] == progress["cache_misses"] > 0
    root = view["nodes"][0]
    stops = [n for n in view["nodes"] if (n["action"] or "").startswith("stop")]
    assert root["page_cache"] is None and stops and all(n["page_cache"] is None for n in stops)


def test_each_node_lists_the_calls_that_made_it_and_the_one_that_expanded_it(ran: Ran) -> None:
    view = get(ran, f"/v1/jobs/{ran.job_id}/inspector")
    with ran.sessions() as session:
        calls = session.scalars(select(ModelCall).where(ModelCall.job_id == ran.job_id)).all()
    attributed = 0
    for summary in view["nodes"]:
        detail = get(ran, f"/v1/jobs/{ran.job_id}/nodes/{summary['id']}")
        roles = Counter((c["role"], c["purpose"]) for c in detail["calls"])
        attributed += len(detail["calls"])
        assert roles[("policy", "expanded")] == int(summary["expanded"]), summary  # one proposal each
        assert set(roles) <= {("policy", "expanded"), ("world_model", "made"), ("reward", "made")}
        if summary["id"] == 0:
            assert roles[("world_model", "made")] == roles[("reward", "made")] == 0
            continue
        assert roles[("reward", "made")] == 1, summary  # every child here was scored
        predicted = roles[("world_model", "made")]
        if summary["action"].startswith("stop"):
            assert predicted == 0  # a stop keeps its parent's page
        elif predicted == 0:
            assert summary["page_cache"] == "hit"  # its URL was known: the cached page, no model
        for call in detail["calls"]:
            assert call["prompt_tokens"] > 0 and call["completion_tokens"] > 0 and call["latency_s"] >= 0
    # every search call is some node's; only extraction's calls (reflections, closing-step
    # proposals, filed under no iteration) are the job's alone
    extraction = [c for c in calls if c.iteration is None]
    assert {c.role for c in extraction} == {"reflection", "policy"}
    assert attributed == len(calls) - len(extraction)
    assert all(c.node_index is None for c in extraction)


def test_a_node_in_full_has_its_page_reason_and_the_diff_against_its_parents_page(ran: Ran) -> None:
    tree = {n["id"]: n for n in get(ran, f"/v1/jobs/{ran.job_id}/tree")["nodes"]}
    child = next(n for n in tree.values() if n["depth"] == 2 and n["terminal_reason"] != "failed")
    detail = get(ran, f"/v1/jobs/{ran.job_id}/nodes/{child['id']}")
    assert {k: detail[k] for k in child} == child
    expected = diff_observations(tree[child["parent_id"]]["observation"], child["observation"])
    diff = detail["diff"]
    assert diff["parent_id"] == child["parent_id"]
    assert diff["added"] == [e.id for e in expected.added]
    assert diff["removed"] == [e.line for e in expected.removed]
    assert [c["id"] for c in diff["changed"]] == [b.id for _, b in expected.changed]
    assert diff["summary"] == expected.to_text() and expected  # the step changed the page
    assert get(ran, f"/v1/jobs/{ran.job_id}/nodes/0")["diff"] is None


def test_unknown_jobs_and_nodes_are_404_and_a_bad_node_id_422(ran: Ran) -> None:
    nodes = len(get(ran, f"/v1/jobs/{ran.job_id}/tree")["nodes"])
    missing = ran.client.get(f"/v1/jobs/{ran.job_id}/nodes/{nodes}")
    assert missing.status_code == 404 and f"no node {nodes}" in missing.json()["detail"]
    assert ran.client.get("/v1/jobs/nope/inspector").status_code == 404
    assert ran.client.get("/v1/jobs/nope/nodes/0").status_code == 404
    for bad in ("-1", "x", str(2**40)):
        response = ran.client.get(f"/v1/jobs/{ran.job_id}/nodes/{bad}")
        assert response.status_code == 422 and response.json()["kind"] == "validation", bad


def test_the_data_needs_the_token_and_the_page_shells_hold_none(ran: Ran) -> None:
    anonymous = TestClient(ran.client.app)
    for path in ("inspector", "nodes/0", "inspector.html"):
        url = f"/v1/jobs/{ran.job_id}/{path}"
        assert anonymous.get(url).status_code == 401
        assert anonymous.get(url, headers={"Authorization": "Bearer wrong"}).status_code == 401
    shell = anonymous.get(f"/ui/jobs/{ran.job_id}")
    assert shell.status_code == 200 and shell.headers["content-type"].startswith("text/html")
    objective = get(ran, f"/v1/jobs/{ran.job_id}")["objective"]
    assert objective not in shell.text and html.escape(objective) not in shell.text
    injected = anonymous.get("/ui/jobs/%3Cb%3Ex%22")  # the id in the path is escaped into the shell
    assert "&lt;b&gt;x&quot;" in injected.text and "<b>x" not in injected.text
    assert anonymous.get("/ui/").status_code == 200
    assert anonymous.get("/ui/static/inspector.js").status_code == 200
    assert anonymous.get("/ui/static/..%2Fpage.py").status_code == 404
    assert anonymous.get("/ui/static/page.py").status_code == 404


def test_the_standalone_page_inlines_everything_it_needs(ran: Ran) -> None:
    response = ran.client.get(f"/v1/jobs/{ran.job_id}/inspector.html")
    assert response.status_code == 200
    page = response.text
    assert not re.search(r"<(script|link)[^>]+(src|href)=", page)  # nothing to fetch
    inlined = re.search(r'<script type="application/json" id="ws-data">(.*?)</script>', page, re.S)
    data = json.loads(inlined[1])
    view = get(ran, f"/v1/jobs/{ran.job_id}/inspector")
    assert data["view"] == view
    assert sorted(map(int, data["details"])) == [n["id"] for n in view["nodes"]]
    assert data["details"]["3"] == get(ran, f"/v1/jobs/{ran.job_id}/nodes/3")
