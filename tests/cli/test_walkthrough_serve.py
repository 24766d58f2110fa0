"""``websynth serve`` mistakes from following the README: a taken port, a checkpoint that is not there.

Before: a taken port was found by uvicorn only after start-up ("address already in use", no hint
of the setting), and ``serve openai --model-path`` of a missing directory printed a traceback.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app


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
