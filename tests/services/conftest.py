"""Fixtures of the model-service tests: real WebArena pages, scripted replies, live uvicorn services."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from common.llm.scripted import ScriptedBackend
from common.observation import parse_observation

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class FixturePage:
    """One real starting page of the fixtures, with what tests need to write replies about it."""

    observation: str
    url: str
    objective: str
    ids: list[str]  # the ids of its interactive elements, in page order

    @property
    def missing_id(self) -> str:
        """An element id that is not on this page."""
        return str(max(int(el.id) for el in parse_observation(self.observation).elements) + 1000)


def _pages(fixtures_dir: Path) -> list[FixturePage]:
    pages = []
    for line in (fixtures_dir / "webarena" / "initial_states.jsonl").read_text().splitlines():
        record = json.loads(line)
        tree = parse_observation(record["state"])
        pages.append(FixturePage(
            observation=record["state"], url=record["start_url"], objective=record["intents"][0],
            ids=[el.id for el in tree.interactive_elements()],
        ))  # fmt: skip
    return pages


@pytest.fixture(scope="session")
def fixture_pages(fixtures_dir: Path) -> list[FixturePage]:
    return _pages(fixtures_dir)


@pytest.fixture(scope="session")
def admin_page(fixture_pages: list[FixturePage]) -> FixturePage:
    """The Magento admin dashboard: the first page of the fixtures, 52 tasks start here."""
    return next(p for p in fixture_pages if p.url.endswith("/admin"))


@pytest.fixture(scope="session")
def forum_page(fixture_pages: list[FixturePage]) -> FixturePage:
    """A Postmill (reddit) page, used as the page a world model predicts."""
    return next(p for p in fixture_pages if ":9999" in p.url and len(p.ids) >= 5)


@dataclass
class ScriptedReplyRounds:
    """A scripted reply function: backend call i is answered with ``rounds[i]``.

    It records what each call asked for (n, seed, temperature, messages) so tests can check the
    role's sampling decisions; a call beyond the scripted rounds fails the test loudly.
    """

    rounds: list[list[str]]
    calls: list[dict] = field(default_factory=list)

    def __call__(
        self, messages: list[dict[str, str]], *, n: int, seed: int | None, temperature: float
    ) -> list[str]:
        self.calls.append({"n": n, "seed": seed, "temperature": temperature, "messages": messages})
        index = len(self.calls) - 1
        if index >= len(self.rounds):
            raise AssertionError(f"backend call {index + 1} but only {len(self.rounds)} rounds were scripted")
        replies = self.rounds[index]
        # A round shorter than n repeats its last reply (a model that keeps saying the same thing).
        return [replies[min(i, len(replies) - 1)] for i in range(n)]

    @property
    def backend(self) -> ScriptedBackend:
        return ScriptedBackend(self)


@pytest.fixture
def scripted() -> Callable[..., ScriptedReplyRounds]:
    """``scripted(round1, round2, ...)``: a ``ScriptedReplyRounds`` whose ``.backend`` a role runs on."""

    def build(*rounds: list[str]) -> ScriptedReplyRounds:
        return ScriptedReplyRounds(list(rounds))

    return build


# --- live services --------------------------------------------------------------------------------


@contextmanager
def run_uvicorn(factory: str, env: dict[str, str], workdir: Path) -> Iterator[str]:
    """Start ``uvicorn --factory <factory>`` as its own process; yield its base URL.

    The listening socket is bound here (port 0) and handed to uvicorn with ``--fd``, so the port
    is known without a race against other tests picking ports at the same moment.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    port = sock.getsockname()[1]
    command = [
        sys.executable,
        "-m",
        "uvicorn",
        "--factory",
        factory,
        "--fd",
        str(sock.fileno()),
        "--log-level",
        "warning",
    ]
    try:
        with run_process(command, f"http://127.0.0.1:{port}", env, workdir, pass_fds=(sock.fileno(),)) as url:
            yield url
    finally:
        sock.close()


def free_port() -> int:
    """A port free right now (for commands that bind by number; the race is accepted there)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextmanager
def run_process(
    command: list[str],
    base_url: str,
    env: dict[str, str],
    workdir: Path,
    ready_path: str = "/healthz",
    pass_fds: tuple[int, ...] = (),
    timeout_s: float = 90,
) -> Iterator[str]:
    """Run a server command until ``base_url + ready_path`` answers 200; stop it afterwards.

    It runs in ``workdir`` with the WEBSYNTH_* variables of this process removed, so neither a
    ``.env`` of the checkout nor the caller's settings leak into it; its log is shown on failure.
    """
    log_path = workdir / f"server-{base_url.rsplit(':', 1)[-1]}.log"
    clean_env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    clean_env.update(PYTHONPATH=str(ROOT), HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    clean_env.setdefault("OMP_NUM_THREADS", "1")  # a server with torch must not spin-wait on 2 shared cores
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            command,
            pass_fds=pass_fds,
            env={**clean_env, **env},
            cwd=workdir,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                pytest.fail(f"{command} exited with {proc.returncode}:\n{log_path.read_text()}")
            try:
                if httpx.get(f"{base_url}{ready_path}", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(
                    f"{command} did not answer {ready_path} within {timeout_s} s:\n{log_path.read_text()}"
                )
            time.sleep(0.1)
        yield base_url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def write_script(path: Path, rules: list[dict], default: str | list[str] | None) -> str:
    """A JSON rules script for ``WEBSYNTH_<ROLE>__LLM__SCRIPT`` (see common.llm.scripted)."""
    body: dict = {"rules": rules}
    if default is not None:
        body["default"] = default
    path.write_text(json.dumps(body))
    return str(path)


@dataclass(frozen=True)
class Service:
    base_url: str
    token: str | None


POLICY_TOKEN = "policy-test-token"
WORLD_MODEL_TOKEN = "world-model-test-token"


@pytest.fixture(scope="session")
def service_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("services")


def _reply(reasoning: str, action: str) -> str:
    return (
        f"Let's think step-by-step. {reasoning} In summary, the next action I will perform is ```{action}```"
    )


@pytest.fixture(scope="session")
def policy_service(service_dir: Path, admin_page: FixturePage, forum_page: FixturePage) -> Iterator[Service]:
    """The policy service with auth, a 4-item batch limit and a 64 kB body limit.

    Its script answers the admin page's objective with 3 distinct actions among 4 replies, the
    forum page's with 3 valid and one naming a missing element, ``NOTHING-USEFUL`` with
    replies that hold no action, and any other objective not at all (the backend fails: 503).
    """
    a, b, field = admin_page.ids[:3]
    rules = [
        {"contains": "OBJECTIVE:\nNOTHING-USEFUL", "reply": "I cannot tell what to do here."},
        {"contains": f"OBJECTIVE:\n{admin_page.objective}\n", "reply": [
            _reply("Reports first.", f"click [{a}]"),
            _reply("Reports again.", f"click [{a}]"),
            _reply("Search the product.", f"type [{field}] [Zing Jump Rope] [0]"),
            _reply("Open the menu.", f"hover [{b}]"),
        ]},
        {"contains": f"OBJECTIVE:\n{forum_page.objective}\n", "reply": [
            *(_reply(f"Post {i}.", f"click [{forum_page.ids[i]}]") for i in range(3)),
            _reply("A ghost.", f"click [{forum_page.missing_id}]"),
        ]},
    ]  # fmt: skip
    script = write_script(service_dir / "policy.json", rules, default=None)
    env = {
        "WEBSYNTH_POLICY__LLM__BACKEND": "scripted",
        "WEBSYNTH_POLICY__LLM__SCRIPT": script,
        "WEBSYNTH_POLICY__LLM__MODEL": "scripted-policy",
        "WEBSYNTH_POLICY__AUTH_TOKEN": POLICY_TOKEN,
        "WEBSYNTH_POLICY__MAX_BATCH": "4",
        "WEBSYNTH_POLICY__MAX_REQUEST_BYTES": "64000",
        "WEBSYNTH_POLICY__K": "3",
        "WEBSYNTH_POLICY__SAMPLES_PER_ROUND": "4",
        "WEBSYNTH_POLICY__MAX_ROUNDS": "2",
    }
    with run_uvicorn("services.app:policy_from_env", env, service_dir) as url:
        yield Service(url, POLICY_TOKEN)


@pytest.fixture(scope="session")
def world_model_service(service_dir: Path, forum_page: FixturePage) -> Iterator[Service]:
    """The world-model service with auth; it predicts the forum page, except for objective GARBAGE."""
    good = (
        "Let's think step-by-step. The link leads to the forum.\nURL: http://forum.example/f/pics\n"
        f"In summary, the next web page observation is ```{forum_page.observation}```"
    )
    rules = [
        {"contains": "OBJECTIVE:\nGARBAGE", "reply": "The page will probably change somehow."},
        {"contains": "Executed action:", "reply": good},
    ]
    script = write_script(service_dir / "world_model.json", rules, default=None)
    env = {
        "WEBSYNTH_WORLD_MODEL__LLM__BACKEND": "scripted",
        "WEBSYNTH_WORLD_MODEL__LLM__SCRIPT": script,
        "WEBSYNTH_WORLD_MODEL__LLM__MODEL": "scripted-world-model",
        "WEBSYNTH_WORLD_MODEL__AUTH_TOKEN": WORLD_MODEL_TOKEN,
        "WEBSYNTH_WORLD_MODEL__RETRIES": "1",
    }
    with run_uvicorn("services.app:world_model_from_env", env, service_dir) as url:
        yield Service(url, WORLD_MODEL_TOKEN)


@pytest.fixture(scope="session")
def reward_service(service_dir: Path) -> Iterator[Service]:
    """The reward service without auth (the token is optional); NO-SCORE objectives get no score."""
    rules = [
        {"contains": "Previously, the action:",
         "reply": _reply("The forum holds no sales data; the reports do.", "go_back")},
        {"contains": "NO-SCORE", "reply": "Reason: I cannot tell."},
        {"contains": "** High-level Instruction **:",
         "reply": "Reason: The agent opened the report.\nScore: 4"},
    ]  # fmt: skip
    script = write_script(service_dir / "reward.json", rules, default=None)
    env = {
        "WEBSYNTH_REWARD__LLM__BACKEND": "scripted",
        "WEBSYNTH_REWARD__LLM__SCRIPT": script,
        "WEBSYNTH_REWARD__LLM__MODEL": "scripted-reward",
    }
    with run_uvicorn("services.app:reward_from_env", env, service_dir) as url:
        yield Service(url, None)


def read_metric(service: Service, sample: str, **labels: str) -> float:
    """One sample of the service's /metrics (0 when the series does not exist yet)."""
    text = httpx.get(f"{service.base_url}/metrics", timeout=10).text
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            if s.name == sample and all(s.labels.get(k) == v for k, v in labels.items()):
                return s.value
    return 0.0


@pytest.fixture
def metric() -> Callable[..., float]:
    """``metric(service, "http_requests_total", handler=..., status=...)``."""
    return read_metric


@pytest.fixture
def server() -> Callable[..., Any]:
    """``with server(command, base_url, env, workdir, ready_path=...) as url``: see ``run_process``."""
    return run_process


@pytest.fixture
def port() -> Callable[[], int]:
    return free_port


@pytest.fixture
def rules_script() -> Callable[..., str]:
    """``rules_script(path, rules, default)``: see ``write_script``."""
    return write_script


@pytest.fixture
def app_server() -> Callable[..., Any]:
    """``with app_server(factory, env, workdir) as url``: see ``run_uvicorn``."""
    return run_uvicorn
