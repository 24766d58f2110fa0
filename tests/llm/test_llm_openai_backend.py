"""The openai backend against the local OpenAI-compatible server, over real HTTP (uvicorn)."""

from __future__ import annotations

import socket

import pytest

from common.llm import (
    BackendSettings,
    Constraint,
    LLMError,
    LLMRequestError,
    LLMTimeout,
    OpenAIBackend,
    ScriptedBackend,
)
from common.llm import build_backend as build
from services.openai_compat import create_app
from tests.helpers.servers import running_server
from tests.llm.faults import FaultInjectingApp

pytestmark = pytest.mark.anyio


def scripted_echo_replies(messages, *, n, seed, temperature):
    """Replies that spell out what arrived, so the test sees each argument cross the wire."""
    return [f"seed={seed} temperature={temperature} choice={i} of {n}" for i in range(n)]


def client(url: str, **kwargs) -> OpenAIBackend:
    kwargs.setdefault("backoff_s", 0.01)
    return OpenAIBackend(f"{url}/v1", "echo", **kwargs)


@pytest.fixture
def scripted_echo_app():
    return create_app(ScriptedBackend(scripted_echo_replies, model="echo"), "echo")


async def test_n_seed_temperature_and_usage_cross_the_wire(scripted_echo_app, messages) -> None:
    with running_server(scripted_echo_app) as url:
        backend = client(url)
        generation = await backend.generate(messages, n=3, seed=9, temperature=0.25)
        await backend.aclose()
    assert generation.texts == [f"seed=9 temperature=0.25 choice={i} of 3" for i in range(3)]
    assert generation.prompt_tokens == sum(len(m["content"].split()) for m in messages)
    assert generation.completion_tokens == 3 * 5
    assert sum(c.completion_tokens for c in generation.completions) == generation.completion_tokens
    assert generation.model == "echo"
    assert generation.latency_s > 0


async def test_stop_and_max_tokens_are_honoured_by_the_server(messages) -> None:
    app = create_app(ScriptedBackend(["click [12]\nObservation: a b c"], model="echo"))
    with running_server(app) as url:
        backend = client(url)
        stopped = await backend.generate(messages, stop=["\nObservation"])
        cut = await backend.generate(messages, max_tokens=1)
        await backend.aclose()
    assert (stopped.texts, stopped.completions[0].finish_reason) == (["click [12]"], "stop")
    assert (cut.texts, cut.completions[0].finish_reason) == (["click"], "length")


async def test_constraint_is_sent_as_structured_outputs(scripted_echo_app, messages) -> None:
    recorder = FaultInjectingApp(scripted_echo_app)
    with running_server(recorder) as url:
        backend = client(url)
        await backend.generate(messages, constraint=Constraint(regex=r"click \[\d+\]"), seed=1, stop=["\n"])
        await backend.generate(messages, constraint=Constraint(choice=["go_back", "stop []"]))
        await backend.generate(messages, constraint=Constraint(json_schema={"type": "object"}))
        await backend.aclose()
    assert [b["structured_outputs"] for b in recorder.bodies] == [
        {"regex": r"click \[\d+\]"},
        {"choice": ["go_back", "stop []"]},
        {"json": {"type": "object"}},
    ]
    assert not [k for body in recorder.bodies for k in body if k.startswith("guided_")]
    first = recorder.bodies[0]
    assert (first["seed"], first["stop"], first["model"], first["n"]) == (1, ["\n"], "echo", 1)
    assert "seed" not in recorder.bodies[1] and "stop" not in recorder.bodies[1]


async def test_tiny_model_behind_the_server_honours_choice_and_seed(tiny_backend, messages) -> None:
    choices = ["click [12]", "go_back", "scroll [down]"]
    with running_server(create_app(tiny_backend, "tiny")) as url:
        backend = OpenAIBackend(f"{url}/v1", "tiny")
        constrained = await backend.generate(messages, n=4, seed=2, constraint=Constraint(choice=choices))
        first = await backend.generate(messages, n=2, seed=5, max_tokens=10)
        again = await backend.generate(messages, n=2, seed=5, max_tokens=10)
        await backend.aclose()
    assert len(constrained.texts) == 4 and all(t in choices for t in constrained.texts)
    direct = await tiny_backend.generate(messages, n=2, seed=5, max_tokens=10)
    assert first.texts == again.texts == direct.texts
    assert (first.prompt_tokens, first.completion_tokens) == (direct.prompt_tokens, direct.completion_tokens)


async def test_server_error_then_success_is_retried(scripted_echo_app, messages) -> None:
    flaky = FaultInjectingApp(scripted_echo_app, fail_first=1, status=503)
    with running_server(flaky) as url:
        backend = client(url, max_retries=2)
        generation = await backend.generate(messages, n=2, seed=4)
        await backend.aclose()
    assert len(flaky.bodies) == 2
    assert flaky.bodies[0] == flaky.bodies[1]
    assert generation.texts == [f"seed=4 temperature=1.0 choice={i} of 2" for i in range(2)]


async def test_rate_limit_with_retry_after_is_retried(scripted_echo_app, messages) -> None:
    limited = FaultInjectingApp(scripted_echo_app, fail_first=2, status=429, headers={"retry-after": "0"})
    with running_server(limited) as url:
        backend = client(url, max_retries=2)
        generation = await backend.generate(messages)
        await backend.aclose()
    assert len(limited.bodies) == 3
    assert generation.texts == ["seed=None temperature=1.0 choice=0 of 1"]


async def test_persistent_server_errors_raise_after_the_bounded_retries(scripted_echo_app, messages) -> None:
    broken = FaultInjectingApp(scripted_echo_app, fail_first=100, status=502)
    with running_server(broken) as url:
        backend = client(url, max_retries=2)
        with pytest.raises(LLMError, match=r"failed after 3 attempts; last: HTTP 502: injected fault 3"):
            await backend.generate(messages)
        await backend.aclose()
    assert len(broken.bodies) == 3


async def test_client_errors_are_not_retried(scripted_echo_app, tiny_backend, messages) -> None:
    recorder = FaultInjectingApp(scripted_echo_app)
    with running_server(recorder) as url:
        backend = OpenAIBackend(f"{url}/v1", "no-such-model", backoff_s=0.01)
        with pytest.raises(LLMRequestError, match="HTTP 404: The model 'no-such-model' does not exist"):
            await backend.generate(messages)
        await backend.aclose()
    assert len(recorder.bodies) == 1

    with running_server(create_app(tiny_backend, "tiny")) as url:
        backend = OpenAIBackend(f"{url}/v1", "tiny", backoff_s=0.01)
        with pytest.raises(LLMRequestError, match=r"HTTP 400: .*not json_schema"):
            await backend.generate(messages, constraint=Constraint(json_schema={"type": "object"}))
        await backend.aclose()


async def test_a_server_slower_than_the_timeout_is_not_sent_the_request_again(
    scripted_echo_app, messages
) -> None:
    """Issue 12: a timeout is reported with its limit, never re-sent to a server still working on it."""
    slow = FaultInjectingApp(scripted_echo_app, delay_s=1.5)
    with running_server(slow) as url:
        backend = client(url, timeout_s=0.2, max_retries=3)
        with pytest.raises(LLMTimeout, match=r"no answer within 0.2 s") as caught:
            await backend.generate(messages)
        await backend.aclose()
    assert caught.value.limit_s == 0.2
    assert len(slow.bodies) == 1


async def test_connection_refused_fails_after_retries(messages) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # closed again before the call: nothing listens there
    backend = OpenAIBackend(f"http://127.0.0.1:{port}/v1", "m", max_retries=1, backoff_s=0.01)
    with pytest.raises(LLMError, match=r"failed after 2 attempts; last: connection failed"):
        await backend.generate(messages)
    await backend.aclose()


async def test_build_backend_reads_openai_settings(scripted_echo_app, messages) -> None:
    with running_server(scripted_echo_app) as url:
        settings = BackendSettings(
            backend="openai", model="echo", base_url=f"{url}/v1", timeout_s=5, max_retries=0
        )
        backend = build(settings)
        generation = await backend.generate(messages, seed=3)
        await backend.aclose()
    assert isinstance(backend, OpenAIBackend)
    assert generation.texts == ["seed=3 temperature=1.0 choice=0 of 1"]


async def test_continuing_a_reply_sends_vllms_chat_extras(messages) -> None:
    draft = {
        "role": "assistant",
        "content": "URL: http://a/cart\nIn summary, the next web page observation is",
    }
    app = create_app(ScriptedBackend([draft["content"] + " ```[1] link 'Cart'```"], model="echo"), "echo")
    recorder = FaultInjectingApp(app)
    with running_server(recorder) as url:
        backend = client(url)
        continued = await backend.generate([*messages, draft], continue_final_message=True)
        await backend.generate(messages)
        with pytest.raises(LLMRequestError, match="assistant message last"):
            await backend.generate(messages, continue_final_message=True)
        await backend.aclose()
    sent, plain = recorder.bodies
    assert (sent["continue_final_message"], sent["add_generation_prompt"]) == (True, False)
    assert sent["messages"][-1] == draft
    assert "continue_final_message" not in plain and "add_generation_prompt" not in plain
    assert continued.texts == [" ```[1] link 'Cart'```"]  # the continuation only
