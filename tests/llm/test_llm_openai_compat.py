"""The local OpenAI-compatible server, called by the official ``openai`` client and by raw HTTP."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import openai
import pytest

from common.llm import LLMError, ScriptedBackend
from services.openai_compat import create_app
from tests.helpers.servers import running_server

ROOT = Path(__file__).resolve().parents[2]
CHOICES = ["click [12]", "go_back", "scroll [down]"]


@pytest.fixture(scope="module")
def tiny_url(tiny_backend):
    with running_server(create_app(tiny_backend, "tiny", api_key="secret")) as url:
        yield url


@pytest.fixture
def sdk(tiny_url) -> openai.OpenAI:
    return openai.OpenAI(base_url=f"{tiny_url}/v1", api_key="secret", max_retries=0, timeout=60)


def test_official_client_parses_a_chat_completion_with_n_and_structured_outputs(sdk, messages) -> None:
    response = sdk.chat.completions.create(
        model="tiny",
        messages=messages,
        n=3,
        seed=6,
        max_tokens=16,
        temperature=1.0,
        extra_body={"structured_outputs": {"choice": CHOICES}},
    )
    assert isinstance(response, openai.types.chat.ChatCompletion)
    assert response.object == "chat.completion" and response.model == "tiny"
    assert [c.index for c in response.choices] == [0, 1, 2]
    assert all(c.message.role == "assistant" and c.message.content in CHOICES for c in response.choices)
    assert all(c.finish_reason == "stop" for c in response.choices)
    usage = response.usage
    assert usage.prompt_tokens > 0 and usage.completion_tokens >= 3
    assert usage.total_tokens == usage.prompt_tokens + usage.completion_tokens


def test_official_client_same_seed_same_choices_other_seed_other_choices(sdk, messages) -> None:
    def sample(seed: int) -> list[str]:
        response = sdk.chat.completions.create(model="tiny", messages=messages, n=2, seed=seed, max_tokens=8)
        return [c.message.content for c in response.choices]

    first = sample(13)
    assert sample(13) == first
    assert sample(14) != first  # the seed reaches the sampler: it is not ignored


def test_official_client_lists_the_model(sdk) -> None:
    assert [m.id for m in sdk.models.list()] == ["tiny"]


def test_official_client_sees_openai_errors(sdk, tiny_url, messages) -> None:
    with pytest.raises(openai.NotFoundError) as not_found:
        sdk.chat.completions.create(model="gpt-4", messages=messages)
    assert not_found.value.code == "model_not_found"
    with pytest.raises(openai.BadRequestError, match="n"):
        sdk.chat.completions.create(model="tiny", messages=messages, n=0)
    with pytest.raises(openai.BadRequestError, match="not json_schema"):
        sdk.chat.completions.create(
            model="tiny", messages=messages, extra_body={"structured_outputs": {"json": {"type": "object"}}}
        )
    wrong_key = openai.OpenAI(base_url=f"{tiny_url}/v1", api_key="wrong", max_retries=0)
    with pytest.raises(openai.AuthenticationError):
        wrong_key.models.list()


def post(url: str, body: object, **kwargs) -> httpx.Response:
    headers = {"authorization": "Bearer secret", **kwargs.pop("headers", {})}
    return httpx.post(f"{url}/v1/chat/completions", json=body, headers=headers, timeout=30, **kwargs)


@pytest.mark.parametrize(
    ("body", "param", "reason"),
    [
        ({"model": "tiny", "messages": []}, "messages", "at least 1"),
        ({"model": "tiny", "messages": [{"role": "tool", "content": "x"}]}, "messages.0.role", "system"),
        (
            {"model": "tiny", "messages": [{"role": "user", "content": [{"type": "text"}]}]},
            "messages.0.content",
            "",
        ),
        (
            {"model": "tiny", "messages": [{"role": "user", "content": "x"}], "temperature": 3},
            "temperature",
            "",
        ),
        (
            {"model": "tiny", "messages": [{"role": "user", "content": "x"}], "max_tokens": 0},
            "max_tokens",
            "",
        ),
        ({"messages": [{"role": "user", "content": "x"}]}, "model", "required"),
        (
            {"model": "tiny", "messages": [{"role": "user", "content": "x"}], "stream": True},
            "stream",
            "streaming",
        ),
        (
            {"model": "tiny", "messages": [{"role": "user", "content": "x"}], "guided_regex": "a+"},
            "guided_regex",
            "structured_outputs instead",
        ),
        (
            {
                "model": "tiny",
                "messages": [{"role": "user", "content": "x"}],
                "structured_outputs": {"grammar": "x"},
            },
            None,
            "unsupported structured_outputs keys",
        ),
        (
            {
                "model": "tiny",
                "messages": [{"role": "user", "content": "x"}],
                "structured_outputs": {"regex": "a", "choice": ["a"]},
            },
            None,
            "exactly one of",
        ),
        (
            {
                "model": "tiny",
                "messages": [{"role": "user", "content": "x"}],
                "structured_outputs": {"regex": "(["},
            },
            None,
            "invalid constraint regex",
        ),
    ],
)
def test_bad_requests_get_400_with_an_openai_error_body(tiny_url, body, param, reason) -> None:
    response = post(tiny_url, body)
    assert response.status_code == 400, response.text
    error = response.json()["error"]
    assert error["type"] == "invalid_request_error"
    assert error["param"] == param
    assert reason in error["message"]


def test_malformed_json_is_a_400(tiny_url) -> None:
    response = httpx.post(
        f"{tiny_url}/v1/chat/completions",
        content=b"{not json",
        headers={"authorization": "Bearer secret", "content-type": "application/json"},
    )
    assert response.status_code == 400
    assert response.json()["error"]["type"] == "invalid_request_error"


def test_missing_key_is_a_401_and_healthz_needs_none(tiny_url, messages) -> None:
    response = post(tiny_url, {"model": "tiny", "messages": messages}, headers={"authorization": ""})
    assert response.status_code == 401
    invalid_and_unauthorized = post(tiny_url, {"model": "tiny"}, headers={"authorization": "Bearer x"})
    assert invalid_and_unauthorized.status_code == 401  # the key is checked before the body
    assert response.json()["error"]["type"] == "authentication_error"
    unauthorized = httpx.get(f"{tiny_url}/v1/models")
    assert unauthorized.status_code == 401
    assert unauthorized.json()["error"]["code"] == "invalid_api_key"
    assert httpx.get(f"{tiny_url}/healthz").json() == {
        "status": "ok",
        "backend": "transformers",
        "model": "tiny",
    }
    unknown = httpx.get(f"{tiny_url}/v1/embeddings")
    assert unknown.status_code == 404 and unknown.json()["error"]["type"] == "invalid_request_error"


def test_a_failing_backend_is_a_503_server_error(messages) -> None:
    def broken(msgs, *, n, seed, temperature):
        raise LLMError("model crashed")

    with running_server(create_app(ScriptedBackend(broken), "s")) as url:
        response = httpx.post(f"{url}/v1/chat/completions", json={"model": "s", "messages": messages})
    assert response.status_code == 503
    error = response.json()["error"]
    assert error["type"] == "server_error" and "model crashed" in error["message"]


@pytest.mark.anyio
async def test_max_completion_tokens_is_read_and_unknown_fields_are_ignored(
    tiny_url, tiny_backend, messages
) -> None:
    body = {"model": "tiny", "messages": messages, "max_completion_tokens": 3, "temperature": 0, "user": "u1"}
    response = post(tiny_url, body)
    assert response.status_code == 200, response.text
    direct = await tiny_backend.generate(messages, max_tokens=3, temperature=0)
    assert response.json()["choices"][0]["message"]["content"] == direct.texts[0]
    assert response.json()["usage"]["completion_tokens"] == direct.completion_tokens


def test_serve_runs_a_real_uvicorn_process_from_settings(tmp_path) -> None:
    """``serve`` (what ``websynth serve openai`` calls) in its own process, called over HTTP."""
    script = tmp_path / "replies.json"
    script.write_text(json.dumps({"replies": ["click [12]", "go_back"]}))
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    code = (
        "from common.settings import BackendSettings\n"
        "from services.openai_compat import serve\n"
        f"serve(BackendSettings(backend='scripted', model='demo', script={str(script)!r}), port={port}, "
        "log_level='warning')\n"
    )
    process = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while True:  # the server listens first and loads the model in the background
            try:
                answer = httpx.get(f"{url}/healthz", timeout=1)
                if answer.status_code == 200:
                    health = answer.json()
                    break
            except httpx.TransportError:
                pass
            assert process.poll() is None, "the server process exited"
            assert time.monotonic() < deadline, "the server did not become ready"
            time.sleep(0.1)
        sdk = openai.OpenAI(base_url=f"{url}/v1", api_key="EMPTY", max_retries=0)
        response = sdk.chat.completions.create(
            model="demo", messages=[{"role": "user", "content": "hi"}], n=2
        )
    finally:
        process.terminate()
        process.wait(timeout=10)
    assert health == {"status": "ok", "backend": "scripted", "model": "demo"}
    assert [c.message.content for c in response.choices] == ["click [12]", "go_back"]
    assert response.usage.completion_tokens == 3


@pytest.mark.parametrize(
    ("flags", "last_role", "param", "reason"),
    [
        (
            {"continue_final_message": True},
            "assistant",
            "add_generation_prompt",
            "add_generation_prompt=false",
        ),
        ({"add_generation_prompt": False}, "assistant", "add_generation_prompt", "only served with"),
        (
            {"continue_final_message": True, "add_generation_prompt": False},
            "user",
            "messages",
            "assistant message last",
        ),
    ],
)
def test_inconsistent_continuation_flags_are_a_400(
    tiny_url, messages, flags, last_role, param, reason
) -> None:
    turns = [*messages, {"role": last_role, "content": "URL: http://localhost:7770/"}]
    response = post(tiny_url, {"model": "tiny", "messages": turns, "max_tokens": 4, **flags})
    assert response.status_code == 400, response.text
    error = response.json()["error"]
    assert error["param"] == param and reason in error["message"]


@pytest.mark.anyio
async def test_continue_final_message_is_served_as_vllm_serves_it(tiny_url, tiny_backend, messages) -> None:
    turns = [*messages, {"role": "assistant", "content": "URL: http://localhost:7770/\n"}]
    flags = {"continue_final_message": True, "add_generation_prompt": False}
    response = post(
        tiny_url, {"model": "tiny", "messages": turns, "max_tokens": 5, "temperature": 0, **flags}
    )
    assert response.status_code == 200, response.text
    direct = await tiny_backend.generate(turns, max_tokens=5, temperature=0, continue_final_message=True)
    assert response.json()["choices"][0]["message"]["content"] == direct.texts[0]
    assert response.json()["usage"]["prompt_tokens"] == direct.prompt_tokens


def test_a_backend_that_cannot_continue_a_message_is_a_400(messages) -> None:
    def reply(msgs, *, n, seed, temperature):
        return ["x"] * n

    class ScriptedOneTurnBackend(ScriptedBackend):
        """A backend whose generate has no continue_final_message (as the scripted one had)."""

        async def generate(self, messages, **kwargs):
            return await super().generate(messages, **kwargs)

    turns = [*messages, {"role": "assistant", "content": "so far"}]
    flags = {"continue_final_message": True, "add_generation_prompt": False}
    with running_server(create_app(ScriptedOneTurnBackend(reply), "s")) as url:
        response = httpx.post(f"{url}/v1/chat/completions", json={"model": "s", "messages": turns, **flags})
    assert response.status_code == 400
    assert response.json()["error"]["param"] == "continue_final_message"
