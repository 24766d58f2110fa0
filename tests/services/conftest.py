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

import httpx
import pytest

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
class ReplyRounds:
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
def scripted() -> Callable[..., ReplyRounds]:
    """``scripted(round1, round2, ...)``: a ``ReplyRounds`` whose ``.backend`` a role runs on."""

    def build(*rounds: list[str]) -> ReplyRounds:
        return ReplyRounds(list(rounds))

    return build


# --- live services --------------------------------------------------------------------------------


@contextmanager
def run_uvicorn(factory: str, env: dict[str, str], workdir: Path) -> Iterator[str]:
    """Start ``uvicorn --factory <factory>`` as its own process; yield its base URL.

    The listening socket is bound here (port 0) and handed to uvicorn with ``--fd``, so the port
    is known without a race against other tests picking ports at the same moment. The process runs
    in ``workdir`` so that no ``.env`` of the checkout leaks into its settings.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    port = sock.getsockname()[1]
    log_path = workdir / f"uvicorn-{port}.log"
    clean_env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    clean_env["PYTHONPATH"] = str(ROOT)
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "--factory",
                factory,
                "--fd",
                str(sock.fileno()),
                "--log-level",
                "warning",
            ],
            pass_fds=(sock.fileno(),),
            env={**clean_env, **env},
            cwd=workdir,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    base_url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"{factory} exited with {proc.returncode}:\n{log_path.read_text()}")
            try:
                if httpx.get(f"{base_url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"{factory} did not answer /healthz within 60 s:\n{log_path.read_text()}")
            time.sleep(0.1)
        yield base_url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        sock.close()


def write_script(path: Path, rules: list[dict], default: str | list[str] | None) -> str:
    """A JSON rules script for ``WEBSYNTH_<ROLE>__LLM__SCRIPT`` (see common.llm.scripted)."""
    body: dict = {"rules": rules}
    if default is not None:
        body["default"] = default
    path.write_text(json.dumps(body))
    return str(path)
