"""``websynth serve ...`` as real processes: each role service from its settings, and the whole CPU
stack of a role service on the ``openai`` backend talking to ``serve openai`` over a local checkpoint."""

from __future__ import annotations

import sys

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
