"""The REST API's contract: auth, validation with reasons, bulk WebArena configs, listing, 404/409.

The app runs over a fresh Postgres database and sends jobs to a real RabbitMQ queue (no worker
here: the queue's depth shows what was sent)."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from amqp.exceptions import NotFound
from fastapi.testclient import TestClient
from kombu import Connection

from common.settings import Settings
from services.search.api import create_app
from tests.search_service.harness import BROKER
from tests.search_service.scripted_site import OBJECTIVE, Site

TOKEN = "api-secret"


@pytest.fixture
def queue() -> Iterator[str]:
    name = f"websynth.test.{uuid.uuid4().hex[:10]}"
    yield name
    with Connection(BROKER) as conn:
        conn.default_channel.queue_delete(name)


@pytest.fixture
def client(pg_url: str, queue: str) -> Iterator[TestClient]:
    settings = Settings(database_url=pg_url, broker_url=BROKER, search={"auth_token": TOKEN, "queue": queue})
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        yield c


def queued_messages(queue: str) -> int:
    """Messages waiting in ``queue``; 0 when nothing was ever sent (the queue does not exist yet)."""
    with Connection(BROKER) as conn:
        try:
            return conn.default_channel.queue_declare(queue, passive=True).message_count
        except NotFound:
            return 0


def job_body(site: Site, **extra) -> dict:
    return {"objective": OBJECTIVE, "start_url": site.root_url, "observation": site.root_page, **extra}


def test_bearer_token_is_required_on_v1_routes_and_not_on_ops_routes(client: TestClient, site: Site) -> None:
    anonymous = TestClient(client.app)
    missing = anonymous.get("/v1/jobs")
    assert missing.status_code == 401 and "missing bearer token" in missing.json()["detail"]
    assert missing.headers["www-authenticate"] == "Bearer"
    wrong = anonymous.post("/v1/jobs", json=job_body(site), headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and wrong.json()["detail"] == "invalid bearer token"
    assert client.get("/v1/jobs").json()["total"] == 0  # the refused submission stored nothing
    assert anonymous.get("/healthz").json() == {"status": "ok", "role": "search"}
    assert "/v1/jobs/{job_id}/tree" in anonymous.get("/openapi.json").json()["paths"]
    metrics = anonymous.get("/metrics").text
    assert 'http_requests_total{handler="/v1/jobs",method="GET",status="401"} 1.0' in metrics
    assert 'http_requests_total{handler="/v1/jobs",method="POST",status="401"} 1.0' in metrics


def test_submit_stores_resolved_settings_and_queues_it(client: TestClient, queue: str, site: Site) -> None:
    answer = client.post("/v1/jobs", json=job_body(site, iterations=5, seed=42, task_id="t7"))
    assert answer.status_code == 201
    job = client.get(f"/v1/jobs/{answer.json()['id']}").json()
    assert (job["status"], job["task_id"], job["attempts"]) == ("queued", "t7", 0)
    defaults = Settings().search
    assert job["settings"]["iterations"] == 5 and job["settings"]["seed"] == 42
    assert job["settings"]["max_depth"] == defaults.max_depth  # not given: the service default
    assert job["progress"]["iterations"] == 0 and job["cost"]["model_calls"] == 0
    assert queued_messages(queue) == 1


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"observation": "just some words, no tree"}, "the start page has no elements"),
        ({"objective": ""}, "objective: String should have at least 1 character"),
        ({"iterations": 0}, "iterations: Input should be greater than or equal to 1"),
        ({"observation": None}, "observation: Input should be a valid string"),
        ({"k": 99}, "k: Input should be less than or equal to 32"),
        # a job needs its start page and its URL (issue 12), and says how to get them
        ({"start_url": ""}, "no start_url: the job needs the URL of its start page (`websynth capture URL`"),
        ({"observation": ""}, "observation: String should have at least 1 character"),
        ({"policy_timeout_s": 0}, "policy_timeout_s: Input should be greater than 0"),
        ({"policy_max_tokens": 0}, "policy_max_tokens: Input should be greater than or equal to 1"),
    ],
)
def test_bad_job_is_refused_with_its_reason_and_nothing_is_queued(
    client: TestClient, queue: str, site: Site, change: dict, reason: str
) -> None:
    answer = client.post("/v1/jobs", json=job_body(site) | change)
    assert answer.status_code == 422
    assert reason in answer.json()["detail"]
    assert client.get("/v1/jobs").json()["total"] == 0
    assert queued_messages(queue) == 0


def test_body_that_is_not_json_is_a_422(client: TestClient) -> None:
    answer = client.post("/v1/jobs", content=b"{not json", headers={"Content-Type": "application/json"})
    assert answer.status_code == 422 and "not valid JSON" in answer.json()["detail"]


def test_unknown_job_is_404_on_every_route(client: TestClient) -> None:
    for method, path in [
        ("get", ""),
        ("post", "/cancel"),
        ("get", "/tree"),
        ("get", "/trajectories"),
        ("get", "/export.jsonl"),
    ]:
        answer = getattr(client, method)(f"/v1/jobs/nope{path}")
        assert answer.status_code == 404, path
        assert answer.json()["detail"] == "no job with id 'nope'"


def test_bulk_webarena_configs_accept_those_with_a_start_page_and_give_a_reason_for_each_other(
    client: TestClient, queue: str, fixtures_dir: Path
) -> None:
    lines = (fixtures_dir / "webarena/initial_states.jsonl").read_text().splitlines()
    states = [json.loads(line) for line in lines]
    lite = json.loads((fixtures_dir / "webarena/test_webarena_lite.raw.json").read_text())
    usable = dict(lite[0], state=states[0]["state"], start_url=states[0]["start_url"])
    body = [
        usable,
        lite[1],
        "not a config",
        {"state": states[1]["state"], "start_url": "x"},
        dict(lite[2], state="no tree here"),
        dict(lite[3], state=states[0]["state"], start_url=""),
    ]
    answer = client.post("/v1/jobs/bulk", params={"iterations": 3, "seed": 5}, content=json.dumps(body))
    assert answer.status_code == 201
    result = answer.json()
    assert [j["task_id"] for j in result["accepted"]] == [str(lite[0]["task_id"])]
    assert result["accepted"][0]["objective"] == lite[0]["intent"]
    reasons = {r["index"]: r["reason"] for r in result["rejected"]}
    assert set(reasons) == {1, 2, 3, 4, 5}
    assert "no start page" in reasons[1] and "must be a JSON object" in reasons[2]
    assert "no objective" in reasons[3] and "no elements" in reasons[4]
    assert reasons[5].startswith("no start_url")
    job = client.get(f"/v1/jobs/{result['accepted'][0]['id']}").json()
    assert job["settings"]["iterations"] == 3 and job["settings"]["seed"] == 5
    assert queued_messages(queue) == 1


def test_bulk_jsonl_records_with_several_intents_give_one_job_per_intent(
    client: TestClient, queue: str, fixtures_dir: Path
) -> None:
    lines = (fixtures_dir / "webarena/initial_states.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    small = [i for i, r in enumerate(records) if len(r["intents"]) <= 3][:2]
    body = "\n".join(lines[i] for i in small)
    answer = client.post("/v1/jobs/bulk", content=body, headers={"Content-Type": "application/jsonl"})
    assert answer.status_code == 201
    accepted = answer.json()["accepted"]
    expected = [
        (intent, str(tid))
        for i in small
        for intent, tid in zip(records[i]["intents"], records[i]["task_ids"], strict=True)
    ]
    assert [(j["objective"], j["task_id"]) for j in accepted] == expected
    assert queued_messages(queue) == len(expected)


def test_bulk_without_a_usable_config_is_a_422_with_reasons(client: TestClient, fixtures_dir: Path) -> None:
    lite = json.loads((fixtures_dir / "webarena/test_webarena_lite.raw.json").read_text())
    answer = client.post("/v1/jobs/bulk", content=json.dumps(lite[:3]))
    assert answer.status_code == 422
    assert answer.json()["detail"].count("no start page") == 3
    garbage = client.post("/v1/jobs/bulk", content=b"[1, 2")
    assert garbage.status_code == 422 and "nor JSON Lines" in garbage.json()["detail"]
    assert client.get("/v1/jobs").json()["total"] == 0


def test_list_filters_by_status_and_pages_through_jobs(client: TestClient, site: Site) -> None:
    ids = [client.post("/v1/jobs", json=job_body(site, task_id=f"t{i}")).json()["id"] for i in range(5)]
    for job_id in ids[:2]:
        assert client.post(f"/v1/jobs/{job_id}/cancel").json()["status"] == "cancelled"
    cancelled = client.get("/v1/jobs", params={"status": "cancelled"}).json()
    assert cancelled["total"] == 2 and {j["id"] for j in cancelled["items"]} == set(ids[:2])
    first = client.get("/v1/jobs", params={"limit": 3}).json()
    second = client.get("/v1/jobs", params={"limit": 3, "offset": first["next_offset"]}).json()
    assert first["next_offset"] == 3 and second["next_offset"] is None
    assert sorted(j["id"] for j in first["items"] + second["items"]) == sorted(ids)
    assert client.get("/v1/jobs", params={"task_id": "t3"}).json()["items"][0]["id"] == ids[3]
    bad = client.get("/v1/jobs", params={"status": "exploded"})
    assert bad.status_code == 422 and "status" in bad.json()["detail"]
    assert client.get("/v1/jobs", params={"limit": 0}).status_code == 422
    again = client.post(f"/v1/jobs/{ids[0]}/cancel")
    assert again.status_code == 409 and "already finished (cancelled)" in again.json()["detail"]


def test_unreachable_broker_is_a_503_and_the_stored_job_is_failed_not_lost(pg_url: str, site: Site) -> None:
    settings = Settings(database_url=pg_url, broker_url="amqp://guest:guest@127.0.0.1:1//")
    with TestClient(create_app(settings)) as client:
        answer = client.post("/v1/jobs", json=job_body(site))
        assert answer.status_code == 503
        assert "1 of 1 jobs are stored but could not be queued" in answer.json()["detail"]
        jobs = client.get("/v1/jobs", params={"status": "failed"}).json()["items"]
    assert len(jobs) == 1 and jobs[0]["error"].startswith("could not be queued")


def test_the_body_limit_is_the_search_setting(pg_url: str, queue: str, site: Site) -> None:
    settings = Settings(database_url=pg_url, broker_url=BROKER)
    settings.search.queue, settings.search.auth_token = queue, TOKEN
    settings.search.max_request_bytes = 2_000
    body = job_body(site)
    assert len(json.dumps(body)) > 2_000  # a real start page is larger than this limit
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {TOKEN}"}) as small:
        refused = small.post("/v1/jobs", json=body)
        assert refused.status_code == 413 and "2000 bytes" in refused.json()["detail"]
        assert small.get("/v1/jobs").json()["total"] == 0
    assert queued_messages(queue) == 0


def test_a_down_broker_is_named_without_its_password_with_the_setting(pg_url: str, site: Site) -> None:
    settings = Settings(_env_file=None, database_url=pg_url, broker_url="amqp://guest:s3cret@127.0.0.1:1//")
    with TestClient(create_app(settings)) as client:
        answer = client.post("/v1/jobs", json=job_body(site))
    assert answer.status_code == 503
    detail = answer.json()["detail"]
    assert "the broker at amqp://guest:**@127.0.0.1:1// did not take them" in detail
    assert "s3cret" not in detail
    assert "WEBSYNTH_BROKER_URL" in detail and "submit again" in detail


def test_the_token_is_checked_before_a_byte_of_the_body_is_read(client: TestClient) -> None:
    """A request without the token gets its 401 from the headers: the app never asks for the body."""
    import asyncio

    received: list[dict] = []
    sent: list[dict] = []

    async def receive() -> dict:
        received.append({})
        return {"type": "http.request", "body": b"x" * 1_000_000, "more_body": True}

    async def send(message: dict) -> None:
        sent.append(message)

    scope = {
        "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
        "path": "/v1/jobs/bulk", "raw_path": b"/v1/jobs/bulk", "query_string": b"", "root_path": "",
        "headers": [(b"content-type", b"application/json"), (b"content-length", b"50000000")],
        "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80), "scheme": "http",
    }  # fmt: skip
    asyncio.run(client.app(scope, receive, send))
    assert sent[0]["status"] == 401 and received == []


def test_caps_on_start_pages_and_jobs_per_bulk_submit_answer_413_naming_the_limit(
    pg_url: str, queue: str, site: Site, fixtures_dir: Path
) -> None:
    settings = Settings(database_url=pg_url, broker_url=BROKER)
    settings.search.queue, settings.search.auth_token = queue, TOKEN
    settings.search.max_start_page_bytes = len(site.root_page.encode()) - 1
    settings.search.max_bulk_jobs = 2
    with TestClient(create_app(settings), headers={"Authorization": f"Bearer {TOKEN}"}) as small:
        page = small.post("/v1/jobs", json=job_body(site))
        assert page.status_code == 413 and "WEBSYNTH_SEARCH__MAX_START_PAGE_BYTES" in page.json()["detail"]
        many = [{"intents": ["a", "b", "c"], "start_url": site.root_url, "state": "[1] link 'x'"}]
        bulk = small.post("/v1/jobs/bulk", content=json.dumps(many))
        assert bulk.status_code == 413 and "3 jobs, over the limit of 2" in bulk.json()["detail"]
        assert small.get("/v1/jobs").json()["total"] == 0
    assert queued_messages(queue) == 0


def test_a_bulk_config_of_many_intents_is_not_copied_into_every_job(client: TestClient, pg_url: str) -> None:
    intents = [f"intent number {i}" for i in range(40)]
    config = {
        "intents": intents,
        "task_ids": list(range(40)),
        "start_url": "http://x/",
        "state": "[1] link 'x'",
    }
    answer = client.post("/v1/jobs/bulk", content=json.dumps([config]))
    assert answer.status_code == 201 and len(answer.json()["accepted"]) == 40
    from sqlalchemy import create_engine, text

    engine = create_engine(pg_url)
    with engine.connect() as conn:
        stored = [row[0] for row in conn.execute(text("SELECT task_config FROM jobs ORDER BY task_id::int"))]
    engine.dispose()
    assert [c["intent"] for c in stored] == intents and [c["task_id"] for c in stored] == [
        str(i) for i in range(40)
    ]
    assert all("intents" not in c and "task_ids" not in c and "state" not in c for c in stored)
