"""Property-based fuzzing of every HTTP app against its own OpenAPI schema (schemathesis).

Each app runs in process (ASGI) over a scripted backend; the search API over a fresh Postgres
database and a unique RabbitMQ queue that no worker consumes. Every operation gets valid and
invalid requests, and must answer each with no 5xx, a documented status, and a body matching the
documented schema (see ``tests/fuzz/harness.py``). Runs are derandomized: CI sees the same requests
every time. ``WEBSYNTH_FUZZ_EXAMPLES`` raises the number of examples for a longer hunt.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from kombu import Connection

from common.llm.scripted import ScriptedBackend
from common.settings import Settings, WorldModelSettings
from services.app import create_app
from services.search.api import create_app as search_app
from services.world_model.role import WorldModel
from tests.fuzz.apps import (
    MAX_BATCH,
    MAX_REQUEST_BYTES,
    MODEL,
    TOKEN,
    model_service,
    openai_server,
    world_model_reply,
)
from tests.fuzz.harness import fuzz, load_schema
from tests.search_service.databases import create_database, drop_database
from tests.search_service.harness import BROKER

EXAMPLES = int(os.environ.get("WEBSYNTH_FUZZ_EXAMPLES", "100"))
AUTH = {"Authorization": f"Bearer {TOKEN}"}
PAGE = "Tab 0 (current): Shop\n\n[1] RootWebArea 'Shop'\n\t[2] link 'Reports'\n\t[3] textbox 'Search'"


def report(failures: dict[str, str]) -> str:
    return "\n\n".join(f"== {label}\n{text}" for label, text in failures.items())


@pytest.mark.parametrize("role", ["policy", "world_model", "reward"])
def test_model_service_answers_every_request_within_its_schema(role: str) -> None:
    app, backend = model_service(role)
    with TestClient(app):  # runs the lifespan, as uvicorn would
        failures = fuzz(load_schema(app), max_examples=EXAMPLES, headers=AUTH)
    assert not failures, report(failures)
    assert backend.calls, "no fuzzed request reached the model: the fuzzer only hit validation"


def test_openai_compatible_server_answers_every_request_within_its_schema() -> None:
    app, backend = openai_server()
    failures = fuzz(load_schema(app, model=MODEL), max_examples=EXAMPLES, headers=AUTH)
    assert not failures, report(failures)
    assert backend.calls, "no fuzzed request reached the model: the fuzzer only hit validation"


@pytest.fixture(scope="module")
def search_settings() -> Iterator[Settings]:
    url = create_database()
    queue = f"websynth.fuzz.{uuid.uuid4().hex[:10]}"
    yield Settings(database_url=url, broker_url=BROKER, search={"auth_token": TOKEN, "queue": queue})
    drop_database(url)
    with Connection(BROKER) as conn:
        conn.default_channel.queue_delete(queue)


def test_search_api_answers_every_request_within_its_schema(search_settings: Settings) -> None:
    app = search_app(search_settings)
    with TestClient(app, headers=AUTH) as client:
        task = {"start_url": "http://x.test/", "observation": PAGE, "task_id": "t1"}
        jobs = [{"objective": f"Find report {i}", **task} for i in range(2)]
        seeded = [client.post("/v1/jobs", json=job) for job in jobs]
        assert [r.status_code for r in seeded] == [201, 201], [r.text for r in seeded]
        job_ids = [r.json()["id"] for r in seeded]
        schema = load_schema(app, path_values=lambda: job_ids)
        failures = fuzz(schema, max_examples=EXAMPLES, headers=AUTH)
        assert not failures, report(failures)
        stored = client.get("/v1/jobs", params={"limit": 500}).json()["total"]
    assert stored > len(job_ids), "no fuzzed submission was accepted: the fuzzer only hit validation"


def test_a_crash_inside_a_batch_item_fails_the_fuzz_though_the_batch_answers_200() -> None:
    """The rule can fail: a planted bug in the world model's predict (a crash the batch route turns
    into an ``internal:`` item of a 200) is reported, with the same examples CI runs."""
    settings = WorldModelSettings(auth_token=TOKEN, max_request_bytes=MAX_REQUEST_BYTES, max_batch=MAX_BATCH)
    world_model = WorldModel(ScriptedBackend(world_model_reply), settings)

    async def crash(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("planted crash in predict")

    world_model.predict = crash  # type: ignore[method-assign]
    app = create_app("world_model", world_model, settings)
    with TestClient(app):
        failures = fuzz(load_schema(app), max_examples=EXAMPLES, headers=AUTH, shrink=False)
    batch = [label for label in failures if label.endswith("/batch")]
    assert any("no_internal_item_error" in failures[label] for label in batch), report(failures)
