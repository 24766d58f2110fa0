"""``websynth serve ...`` as real processes: each role service from its settings, the whole CPU stack
of a role service on the ``openai`` backend talking to ``serve openai``, and the mistakes (a taken
port, a missing checkpoint, no model configured) as one line each.
"""

from __future__ import annotations

import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from typer.testing import CliRunner

from cli.main import app
from tests.helpers.models import tiny_qwen2_checkpoint


def websynth(*args: str) -> list[str]:
    return [sys.executable, "-m", "cli.main", *args]


def test_serve_lists_the_four_model_commands():
    result = CliRunner().invoke(app, ["serve", "--help"])
    assert result.exit_code == 0
    for command in ("policy", "world-model", "reward", "openai"):
        assert command in result.output


def test_a_misconfigured_backend_is_one_clear_error(monkeypatch):
    monkeypatch.delenv("WEBSYNTH_WORLD_MODEL__LLM__SCRIPT", raising=False)
    monkeypatch.setenv("WEBSYNTH_WORLD_MODEL__LLM__BACKEND", "scripted")
    result = CliRunner().invoke(app, ["serve", "world-model"])
    assert result.exit_code == 2
    assert "cannot start the world-model service" in result.output
    assert "settings.script" in result.output and "WEBSYNTH_WORLD_MODEL__LLM__*" in result.output


@pytest.mark.parametrize(
    ("command", "section", "role"),
    [
        ("policy", "POLICY", "policy"),
        ("world-model", "WORLD_MODEL", "world_model"),
        ("reward", "REWARD", "reward"),
    ],
)
def test_each_role_command_serves_its_settings_section(
    server, port, rules_script, tmp_path, command, section, role
):
    script = rules_script(tmp_path / "script.json", [], default="Reason: fine.\nScore: 3")
    env = {
        f"WEBSYNTH_{section}__LLM__BACKEND": "scripted",
        f"WEBSYNTH_{section}__LLM__SCRIPT": script,
        f"WEBSYNTH_{section}__LLM__MODEL": f"scripted-{command}",
    }
    url = f"http://127.0.0.1:{port()}"
    with server(websynth("serve", command, "--port", url.rsplit(":", 1)[1]), url, env, tmp_path):
        health = httpx.get(f"{url}/healthz", timeout=10).json()
    assert health == {"status": "ok", "role": role, "backend": "scripted", "model": f"scripted-{command}"}


@pytest.mark.slow
def test_policy_service_on_the_openai_backend_over_serve_openai(server, port, tmp_path, forum_page):
    """A CPU user's stack: ``serve openai`` on a local checkpoint, ``serve policy`` pointed at it."""
    model_port, policy_port = port(), port()
    model_url, policy_url = f"http://127.0.0.1:{model_port}", f"http://127.0.0.1:{policy_port}"
    serve_model = websynth(
        "serve", "openai", "--model-path", str(tiny_qwen2_checkpoint()), "--model", "tiny-qwen2",
        "--max-model-len", "8192", "--port", str(model_port),
    )  # fmt: skip
    policy_env = {
        "WEBSYNTH_POLICY__LLM__BACKEND": "openai",
        "WEBSYNTH_POLICY__LLM__BASE_URL": f"{model_url}/v1",
        "WEBSYNTH_POLICY__LLM__MODEL": "tiny-qwen2",
        "WEBSYNTH_POLICY__LLM__MAX_TOKENS": "8",
        "WEBSYNTH_POLICY__K": "2",
        "WEBSYNTH_POLICY__SAMPLES_PER_ROUND": "2",
        "WEBSYNTH_POLICY__MAX_ROUNDS": "1",
    }
    with (
        server(serve_model, model_url, {}, tmp_path, ready_path="/v1/models"),
        server(websynth("serve", "policy", "--port", str(policy_port)), policy_url, policy_env, tmp_path),
    ):
        models = httpx.get(f"{model_url}/v1/models", timeout=10).json()
        health = httpx.get(f"{policy_url}/healthz", timeout=10).json()
        body = {
            "objective": forum_page.objective,
            "observation": forum_page.observation,
            "url": forum_page.url,
        }
        response = httpx.post(f"{policy_url}/v1/propose", json=body, timeout=120)

    assert [m["id"] for m in models["data"]] == ["tiny-qwen2"]
    assert (health["backend"], health["model"]) == ("openai", "tiny-qwen2")
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["usage"]["calls"] == 1
    assert result["usage"]["prompt_tokens"] > len(forum_page.observation.split())
    assert 0 < result["usage"]["completion_tokens"] <= 2 * 8
    # a random model's 8 tokens hold no action: both completions came back and were judged
    assert result["shortfall"]["replies"] == 2


@pytest.fixture
def taken_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def _run(*args: str) -> tuple[int, str, BaseException | None]:
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, " ".join(result.output.split()), result.exception


@pytest.mark.parametrize(
    ("command", "what", "setting"),
    [
        (("serve", "policy"), "policy service", "WEBSYNTH_POLICY__PORT"),
        (("serve", "world-model"), "world-model service", "WEBSYNTH_WORLD_MODEL__PORT"),
        (("serve", "search"), "search API", "WEBSYNTH_SEARCH__PORT"),
    ],
)
def test_a_taken_port_names_the_address_and_the_setting_that_moves_it(
    taken_port: int, command: tuple[str, ...], what: str, setting: str
) -> None:
    code, text, exc = _run(*command, "--host", "127.0.0.1", "--port", str(taken_port))
    assert code == 2 and isinstance(exc, SystemExit)
    assert f"cannot start the {what}: 127.0.0.1:{taken_port} is already in use" in text
    assert f"--port or {setting}" in text


def test_serve_openai_on_a_taken_port_says_so_before_loading_a_model(taken_port: int) -> None:
    code, text, exc = _run("serve", "openai", "--model-path", "/nonexistent", "--port", str(taken_port))
    assert code == 2 and isinstance(exc, SystemExit)
    assert f"127.0.0.1:{taken_port} is already in use" in text and "not a directory" not in text


def test_serve_openai_with_a_missing_checkpoint_is_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-checkpoint"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, text, exc = _run("serve", "openai", "--model-path", str(missing), "--port", str(port))
    assert code == 2 and isinstance(exc, SystemExit)
    assert "cannot start the OpenAI-compatible server: transformers backend:" in text
    assert f"model_path {missing} is not a directory" in text
    assert "Traceback" not in text


def test_a_role_service_with_no_model_configured_says_how_to_choose_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)  # no .env file
    for name in ("BACKEND", "SCRIPT"):
        monkeypatch.delenv(f"WEBSYNTH_WORLD_MODEL__LLM__{name}", raising=False)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, text, exc = _run("serve", "world-model", "--port", str(port))
    assert code == 2 and isinstance(exc, SystemExit)
    assert "cannot start the world-model service: the scripted backend needs settings.script" in text
    assert "No model is configured: set WEBSYNTH_WORLD_MODEL__LLM__BACKEND" in text
    assert "WEBSYNTH_WORLD_MODEL__LLM__SCRIPT=example_site.scripted:world_model" in text


def test_the_search_api_refuses_an_open_address_without_a_token(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, taken_port: int
) -> None:
    monkeypatch.chdir(tmp_path)  # no .env file
    monkeypatch.delenv("WEBSYNTH_SEARCH__AUTH_TOKEN", raising=False)
    open_bind = ("serve", "search", "--host", "0.0.0.0", "--port", str(taken_port))
    code, text, exc = _run(*open_bind)
    assert code == 2 and isinstance(exc, SystemExit)
    assert "refusing to start the search API on 0.0.0.0, which other machines can reach" in text
    assert "set WEBSYNTH_SEARCH__AUTH_TOKEN" in text and "--insecure" in text
    # told --insecure (or given a token) it goes on, to the port check: the port is taken, nothing starts
    code, text, _ = _run(*open_bind, "--insecure")
    assert code == 2 and "is already in use" in text and "refusing" not in text
    monkeypatch.setenv("WEBSYNTH_SEARCH__AUTH_TOKEN", "s3cret")
    code, text, _ = _run(*open_bind)
    assert code == 2 and "is already in use" in text


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("localhost", True), ("0.0.0.0", False),
     ("::", False), ("192.168.1.20", False), ("search.internal", False)],
)  # fmt: skip
def test_which_addresses_count_as_this_machine_only(host: str, loopback: bool) -> None:
    from cli.serve import is_loopback

    assert is_loopback(host) is loopback
