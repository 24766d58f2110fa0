"""The concrete requests the fuzzer found answered with a 500 (or outside the schema), kept as tests.

Each was a crash before its fix: PostgreSQL refusing NUL characters, lone surrogates, NaN or a
64-bit overflow deep inside a query; the task-file parser meeting bytes or JSON it did not expect;
a seed no backend can take. Each must now be a 4xx that says what was wrong, with nothing stored,
queued or sent to a model. Also here: auth and size limits answer before any work is done.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from kombu import Connection

from common.settings import Settings
from services.search.api import create_app as search_app
from tests.fuzz.apps import MAX_REQUEST_BYTES, MODEL, TOKEN, model_service, openai_server
from tests.search_service.databases import create_database, drop_database
from tests.search_service.harness import BROKER

AUTH = {"Authorization": f"Bearer {TOKEN}"}
PAGE = "Tab 0 (current): Shop\n\n[1] RootWebArea 'Shop'\n\t[2] link 'Reports'"
JSON = {"Content-Type": "application/json"}


@pytest.fixture(scope="module")
def search() -> Iterator[TestClient]:
    url = create_database()
    queue = f"websynth.fuzz.{uuid.uuid4().hex[:10]}"
    settings = Settings(database_url=url, broker_url=BROKER, search={"auth_token": TOKEN, "queue": queue})
    with TestClient(search_app(settings), headers=AUTH, raise_server_exceptions=False) as client:
        yield client
    drop_database(url)
    with Connection(BROKER) as conn:
        conn.default_channel.queue_delete(queue)


def stored_jobs(client: TestClient) -> int:
    return client.get("/v1/jobs").json()["total"]


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"objective": "Find\x00it"}, "objective: Value error, must not contain NUL (\\u0000) characters"),
        ({"start_url": "http://x/\x00"}, "start_url: Value error, must not contain NUL"),
        ({"observation": PAGE + "\x00"}, "observation: Value error, must not contain NUL"),
        ({"task_id": "\x00"}, "task_id: Value error, must not contain NUL"),
        ({"seed": 2**64}, "seed: Input should be less than or equal to 9223372036854775807"),
    ],
)
def test_unstorable_job_is_a_422_naming_the_field(search: TestClient, change: dict, reason: str) -> None:
    before = stored_jobs(search)
    answer = search.post("/v1/jobs", json={"objective": "Find it", "observation": PAGE} | change)
    assert answer.status_code == 422, answer.text
    assert reason in answer.json()["detail"]
    assert stored_jobs(search) == before


@pytest.mark.parametrize(
    ("path", "params", "reason"),
    [
        ("/v1/jobs/a%00b", {}, "path.job_id: Value error, must not contain NUL"),
        ("/v1/jobs/a%00b/export.jsonl", {}, "path.job_id: Value error, must not contain NUL"),
        ("/v1/jobs", {"task_id": "\x00"}, "query.task_id: Value error, must not contain NUL"),
        ("/v1/export.jsonl", {"task_id": "t\x00"}, "query.task_id: Value error, must not contain NUL"),
        (
            "/v1/jobs",
            {"offset": 2**63},
            "query.offset: Input should be less than or equal to 9223372036854775807",
        ),
    ],
)
def test_unsearchable_lookup_is_a_422_naming_the_parameter(
    search: TestClient, path: str, params: dict, reason: str
) -> None:
    answer = search.get(path, params=params)
    assert answer.status_code == 422, answer.text
    assert reason in answer.json()["detail"]


CONFIG = b'"intent": "Find it", "start_url": "http://x", "state": "[1] link \'Reports\'"'


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        (b"\xff\xfe[", "the task-config file is not UTF-8 text"),
        (b"[{" + CONFIG + b', "eval": NaN}]', "NaN is not a JSON number"),
        (b"{" + CONFIG + b"}\n{" + CONFIG + b', "eval": -Infinity}', "-Infinity is not a JSON number"),
        (b"[{" + CONFIG + b', "eval": 1e999}]', "config 0: config.eval holds the number inf"),
        (b"[" * 50_000 + b"]" * 50_000, "the task-config file is nested too deeply"),
        (b"[{" + CONFIG + b', "eval": ' + b"9" * 5000 + b"}]", "Exceeds the limit (4300 digits)"),
        (b"[{" + CONFIG + b', "\\udfff": 1}]', "config 0: config has a key with a lone UTF-16 surrogate"),
        (b"[{" + CONFIG + b', "eval": {"x": ["\\u0000"]}}]', "config 0: config.eval.x.0 holds a NUL"),
        (b"[{" + CONFIG + b', "task_id": "t\\u0000"}]', "config 0: config.task_id holds a NUL"),
        (
            b'[{"intents": ["Find it"], "task_ids": {"a": 1}, "state": "[1] link \'x\'"}]',
            "config 0: 'task_ids' must be a list",
        ),
        (
            b'[{"intents": ["Find it"], "task_ids": 7, "state": "[1] link \'x\'"}]',
            "'task_ids' must be a list",
        ),
    ],
)
def test_unusable_task_file_is_a_422_with_its_reason(search: TestClient, body: bytes, reason: str) -> None:
    before = stored_jobs(search)
    answer = search.post("/v1/jobs/bulk", content=body, headers=JSON)
    assert answer.status_code == 422, answer.text
    assert reason in answer.json()["detail"]
    assert stored_jobs(search) == before


def test_a_bad_config_does_not_sink_the_good_ones_beside_it(search: TestClient) -> None:
    body = b"[{" + CONFIG + b"}, {" + CONFIG + b', "eval": "\\ud800"}]'
    answer = search.post("/v1/jobs/bulk", content=body, headers=JSON)
    assert answer.status_code == 201, answer.text
    result = answer.json()
    assert [job["objective"] for job in result["accepted"]] == ["Find it"]
    assert [(r["index"], r["reason"]) for r in result["rejected"]] == [
        (1, "config.eval holds a lone UTF-16 surrogate (an escape like \\ud800 without its pair)")
    ]


def test_search_refuses_an_unauthenticated_submission_before_storing_it(search: TestClient) -> None:
    before = stored_jobs(search)
    anonymous = TestClient(search.app)
    for path, body in [("/v1/jobs", b'{"objective": "x"}'), ("/v1/jobs/bulk", b"[{" + CONFIG + b"}]")]:
        answer = anonymous.post(path, content=body, headers=JSON)
        assert answer.status_code == 401 and answer.json()["kind"] == "unauthorized", answer.text
    assert stored_jobs(search) == before


# --- model services -----------------------------------------------------------------------------

VALID = {
    "policy": ("/v1/propose", {"objective": "Open the reports", "observation": PAGE}),
    "world_model": ("/v1/predict", {"observation": PAGE, "action": "click [2]"}),
    "reward": ("/v1/score", {"objective": "Open the reports", "observation": PAGE}),
}


@pytest.mark.parametrize("role", sorted(VALID))
def test_a_seed_no_backend_can_take_is_a_422_before_the_model_is_called(role: str) -> None:
    app, backend = model_service(role)
    path, body = VALID[role]
    with TestClient(app, headers=AUTH) as client:
        answer = client.post(path, json=body | {"seed": -(2**63) - 1})
        assert answer.status_code == 422, answer.text
        assert (
            "seed: Input should be greater than or equal to -9223372036854775808" in answer.json()["detail"]
        )
        assert backend.calls == []
        assert client.post(path, json=body | {"seed": 2**63 - 1}).status_code == 200
    assert len(backend.calls) >= 1


@pytest.mark.parametrize("role", sorted(VALID))
def test_auth_and_size_are_checked_before_the_model_is_called(role: str) -> None:
    app, backend = model_service(role)
    path, body = VALID[role]
    with TestClient(app) as client:
        missing = client.post(path, json=body)
        wrong = client.post(path, json=body, headers={"Authorization": "Bearer nope"})
        huge = client.post(path, json=body | {"url": "x" * MAX_REQUEST_BYTES}, headers=AUTH)
    assert (missing.status_code, wrong.status_code, huge.status_code) == (401, 401, 413)
    assert "exceeds the limit of 200000 bytes" in huge.json()["detail"]
    assert backend.calls == []


# --- the OpenAI-compatible server ---------------------------------------------------------------


def test_openai_server_refuses_a_huge_body_and_an_overflowing_seed_in_openai_error_form() -> None:
    app, backend = openai_server()
    chat = {"model": MODEL, "messages": [{"role": "user", "content": "hi"}]}
    with TestClient(app, headers=AUTH) as client:
        huge = client.post("/v1/chat/completions", json=chat | {"user": "x" * MAX_REQUEST_BYTES})
        seed = client.post("/v1/chat/completions", json=chat | {"seed": 2**64})
        anonymous = client.post("/v1/chat/completions", json=chat, headers={"Authorization": ""})
    assert huge.status_code == 413 and huge.json()["error"]["code"] == "request_too_large"
    assert seed.status_code == 400
    assert seed.json()["error"]["param"] == "seed"
    assert anonymous.status_code == 401 and anonymous.json()["error"]["code"] == "invalid_api_key"
    assert backend.calls == []


def test_openai_server_documents_the_errors_it_answers() -> None:
    app, _ = openai_server()
    responses = TestClient(app).get("/openapi.json").json()["paths"]["/v1/chat/completions"]["post"]
    documented = responses["responses"]
    for status in ("400", "401", "404", "413", "503"):
        error = documented[status]["content"]["application/json"]["schema"]
        assert error == {"$ref": "#/components/schemas/ErrorResponse"}, status


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        (b'{"a":' * 5_000 + b"1" + b"}" * 5_000, "body is not valid JSON (nested too deeply)"),
        (b'{"objective": "x", "seed": ' + b"9" * 5000 + b"}", "body is not valid JSON (Exceeds the limit"),
    ],
)
def test_json_python_cannot_read_is_a_422_not_an_undocumented_400(body: bytes, reason: str) -> None:
    app, backend = model_service("policy")
    with TestClient(app, headers=AUTH) as client:
        answer = client.post("/v1/propose", content=body, headers=JSON)
        documented = client.get("/openapi.json").json()["paths"]["/v1/propose"]["post"]["responses"]
    assert answer.status_code == 422 and str(answer.status_code) in documented
    assert answer.json()["detail"].startswith(reason)
    assert backend.calls == []


def test_a_lone_surrogate_reaching_a_prompt_is_refused_before_the_tokenizer_sees_it() -> None:
    """JSON carries "\\ud800" into unconstrained fields (url, reasoning); tokenizers raise TypeError."""
    app, backend = model_service("policy")
    body = b'{"objective": "Open it", "observation": "[1] link \'x\'", "url": "http://x/\\ud800"}'
    with TestClient(app, headers=AUTH) as client:
        answer = client.post("/v1/propose", content=body, headers=JSON)
    assert answer.status_code == 422 and answer.json()["kind"] == "unservable"
    assert "is not valid Unicode text: a lone surrogate" in answer.json()["detail"]
    assert backend.calls == []

    app, backend = openai_server()
    chat = b'{"model": "%s", "messages": [{"role": "user", "content": "hi \\udfff"}]}' % MODEL.encode()
    with TestClient(app, headers=AUTH) as client:
        answer = client.post("/v1/chat/completions", content=chat, headers=JSON)
    assert answer.status_code == 400
    assert "message 0 is not valid Unicode text" in answer.json()["error"]["message"]
    assert backend.calls == []
