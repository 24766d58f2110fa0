"""The local OpenAI-compatible server as a serving engine, on the tiny model under real uvicorn.

A client that disconnects or times out cancels its generation (measured in decoding steps after
the disconnect); a full queue answers 503 with ``Retry-After``; ``/health`` is ready only once
the model is loaded; ``/metrics`` and the logs say what happened.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator
from urllib.parse import urlsplit

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from common.llm import LLMError
from common.llm.openai_backend import OpenAIBackend
from common.llm.transformers_backend import TransformersBackend
from services.openai_compat import create_app
from tests.helpers.servers import running_server

# Greedy decoding of the tiny random model repeats one token and never ends the text, so a request
# for this many tokens keeps generating (several seconds) until it is cancelled.
LONG = 1900


@pytest.fixture(scope="module")
def backend(tiny_checkpoint) -> TransformersBackend:
    """A backend of this module's own, so its decode counters count only these tests."""
    return TransformersBackend(tiny_checkpoint, model="tiny", device="cpu")


def wait_for(condition: Callable[[], bool], what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.002)


def body(messages, max_tokens: int = LONG) -> dict:
    return {"model": "tiny", "messages": messages, "max_tokens": max_tokens, "temperature": 0}


def open_request(url: str, payload: dict) -> socket.socket:
    """A plain HTTP/1.1 client: send a chat completion and keep the connection open, unread."""
    parts = urlsplit(url)
    data = json.dumps(payload).encode()
    sock = socket.create_connection((parts.hostname, parts.port))
    head = (
        f"POST /v1/chat/completions HTTP/1.1\r\nHost: {parts.netloc}\r\n"
        f"Content-Type: application/json\r\nContent-Length: {len(data)}\r\n\r\n"
    )
    sock.sendall(head.encode() + data)
    return sock


def hang_up(sock: socket.socket) -> None:
    sock.shutdown(socket.SHUT_RDWR)
    sock.close()


def metric(url: str, name: str, **labels: str) -> float:
    text = httpx.get(f"{url}/metrics").text
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                return sample.value
    return 0.0


@pytest.fixture
def served(backend) -> Iterator[str]:
    with running_server(create_app(backend, "tiny", max_concurrency=1, max_queue=1)) as url:
        yield url


def test_a_client_that_disconnects_stops_the_generation_within_one_step(served, backend, messages) -> None:
    before = backend.stats.cancelled
    sock = open_request(served, body(messages))
    wait_for(lambda: backend.running is not None and backend.running.steps >= 5, "the generation to start")
    run = backend.running
    steps_at_disconnect = run.steps
    hang_up(sock)
    wait_for(lambda: backend.stats.cancelled == before + 1, "the server to cancel the generation")

    assert backend.stats.last_cancelled is run
    after_disconnect = run.steps - steps_at_disconnect
    print(f"tokens generated after the disconnect: {after_disconnect} (of {LONG - steps_at_disconnect} left)")
    assert run.steps_after_cancel <= 1  # the step running when the cancel came, no more
    # what the disconnect cost: the server's reaction time plus that one step, not the rest
    assert after_disconnect < 100 and run.steps < LONG
    assert (
        metric(served, "websynth_llm_cancelled_total", reason="client_disconnected", stage="generating") == 1
    )
    assert metric(served, "websynth_llm_tokens_after_cancel_total") >= run.steps_after_cancel
    assert backend.running is None  # the model is free: the next request runs at once
    response = httpx.post(f"{served}/v1/chat/completions", json=body(messages, 4), timeout=60)
    assert response.status_code == 200 and response.json()["usage"]["completion_tokens"] == 4


@pytest.mark.anyio
async def test_a_client_that_times_out_cancels_its_generation(served, backend, messages) -> None:
    """The role services' own client (the openai backend) giving up after its timeout, no retry."""
    before = backend.stats.cancelled
    client = OpenAIBackend(f"{served}/v1", "tiny", timeout_s=0.5, max_retries=0)
    try:
        with pytest.raises(LLMError, match=r"(?i)timed? ?out"):
            await client.generate(messages, max_tokens=LONG, temperature=0)
    finally:
        await client.aclose()
    wait_for(lambda: backend.stats.cancelled == before + 1, "the server to cancel the generation")
    run = backend.stats.last_cancelled
    assert 0 < run.steps < LONG and run.steps_after_cancel <= 1
    assert backend.running is None


def test_a_full_queue_answers_503_with_retry_after_and_queued_requests_can_leave(
    served, backend, messages
) -> None:
    generating = open_request(served, body(messages))
    wait_for(lambda: backend.running is not None, "the first request to generate")
    queued = open_request(served, body(messages))
    wait_for(lambda: httpx.get(f"{served}/health").json()["queue"]["waiting"] == 1, "the second to queue")

    refused = httpx.post(f"{served}/v1/chat/completions", json=body(messages, 4), timeout=60)
    assert refused.status_code == 503
    assert int(refused.headers["Retry-After"]) >= 1
    error = refused.json()["error"]
    assert error["type"] == "server_error" and error["code"] == "queue_full"
    assert "1 requests generating and 1 queued" in error["message"]
    assert metric(served, "websynth_llm_rejected_total", reason="queue_full") == 1
    assert metric(served, "websynth_llm_queue_depth") == 1
    assert metric(served, "websynth_llm_requests_running") == 1

    hang_up(queued)
    wait_for(
        lambda: (
            metric(served, "websynth_llm_cancelled_total", reason="client_disconnected", stage="queued") == 1
        ),
        "the queued request to leave",
    )
    hang_up(generating)
    wait_for(lambda: metric(served, "websynth_llm_requests_running") == 0, "the generation to stop")
    answered = httpx.post(f"{served}/v1/chat/completions", json=body(messages, 4), timeout=60)
    assert answered.status_code == 200


def test_health_is_ready_only_once_the_model_is_loaded(tiny_checkpoint, messages) -> None:
    gate = threading.Event()

    def load() -> TransformersBackend:
        gate.wait(60)
        return TransformersBackend(tiny_checkpoint, model="tiny", device="cpu")

    with running_server(create_app(model_name="tiny", load=load)) as url:
        loading = httpx.get(f"{url}/health")
        assert loading.status_code == 503 and loading.json()["status"] == "loading"
        assert httpx.get(f"{url}/health/live").json() == {"status": "live", "model_status": "loading"}
        assert httpx.get(f"{url}/healthz").status_code == 503
        early = httpx.post(f"{url}/v1/chat/completions", json=body(messages, 4))
        assert early.status_code == 503 and early.json()["error"]["code"] == "model_loading"
        assert int(early.headers["Retry-After"]) >= 1
        assert httpx.get(f"{url}/v1/models").status_code == 503  # the compose readiness probe
        assert metric(url, "websynth_llm_rejected_total", reason="loading") == 1

        gate.set()
        wait_for(lambda: httpx.get(f"{url}/health").status_code == 200, "the model to load")
        ready = httpx.get(f"{url}/health").json()
        assert ready["status"] == "ready" and ready["backend"] == "transformers"
        assert ready["loaded"]["dtype"] == "float32" and ready["loaded"]["parameters"] > 0
        assert httpx.get(f"{url}/healthz").json() == {
            "status": "ok",
            "backend": "transformers",
            "model": "tiny",
        }
        assert httpx.post(f"{url}/v1/chat/completions", json=body(messages, 4)).status_code == 200


def test_a_model_that_fails_to_load_is_reported_and_stops_the_server(tmp_path) -> None:
    failures: list[BaseException] = []

    def load() -> TransformersBackend:
        return TransformersBackend(tmp_path)  # a directory without a checkpoint

    with running_server(create_app(model_name="tiny", load=load, on_load_failure=failures.append)) as url:
        wait_for(lambda: failures, "the load to fail")
        health = httpx.get(f"{url}/health")
        assert health.status_code == 503 and health.json()["status"] == "failed"
        assert "cannot load a checkpoint" in health.json()["error"]
    assert isinstance(failures[0], LLMError)


def test_metrics_and_logs_count_each_requests_tokens_and_time(served, backend, messages, caplog) -> None:
    caplog.set_level(logging.INFO, logger="services.openai_compat.app")
    decoded_before = metric(served, "websynth_llm_decoded_tokens_total")
    response = httpx.post(
        f"{served}/v1/chat/completions", json={**body(messages, 6), "n": 2, "temperature": 1.0, "seed": 3}
    )
    usage = response.json()["usage"]
    assert metric(served, "websynth_llm_completion_tokens_total") == usage["completion_tokens"]
    assert metric(served, "websynth_llm_prompt_tokens_total") == usage["prompt_tokens"]
    chat = {"handler": "/v1/chat/completions", "method": "POST"}
    assert metric(served, "http_requests_total", **chat, status="200") == 1
    assert metric(served, "http_request_duration_seconds_count", **chat) == 1
    assert metric(served, "websynth_llm_queue_wait_seconds_count") == 1
    # two sampled rows of up to 6 steps each were decoded
    assert 2 <= metric(served, "websynth_llm_decoded_tokens_total") - decoded_before <= 12
    line = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("chatcmpl-"))
    assert f"{usage['prompt_tokens']} prompt + {usage['completion_tokens']} completion tokens" in line
    assert "n=2" in line and "generated in" in line and "queued" in line


def test_the_backend_logs_what_it_loaded(tiny_checkpoint, caplog) -> None:
    caplog.set_level(logging.INFO, logger="common.llm.transformers_backend")
    TransformersBackend(tiny_checkpoint, model="tiny", device="cpu")
    line = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("loaded tiny"))
    assert str(tiny_checkpoint) in line
    assert "adapter none" in line and "float32 on cpu" in line and "torch threads" in line
