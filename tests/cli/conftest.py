"""A real search API for the client commands: uvicorn on a free port over a fresh SQLite database.

The jobs it accepts run one at a time in a thread of the test process through the real runner, over the real
roles on the example site's scripted backend (the model services and the Celery worker have their
own tests; here they would only add processes).
"""

from __future__ import annotations

import asyncio
import queue
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import uvicorn

from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from example_site import scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.api import create_app
from services.search.environment import local_environment
from services.search.jobs import JobService
from services.search.runner import run_job
from services.world_model.role import WorldModel

TOKEN = "cli-test-token"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Api:
    url: str
    token: str
    settings: Settings


@pytest.fixture()
def search_api(tmp_path: Path) -> Iterator[Api]:
    settings = Settings(_env_file=None, database_url=f"sqlite:///{tmp_path / 'api.db'}")
    settings.search.auth_token = TOKEN
    upgrade(settings.database_url)
    sessions = session_factory(make_engine(settings.database_url))
    env = local_environment(
        settings,
        sessions,
        policy=Policy(ScriptedBackend(scripted.policy), settings.policy),
        world_model=WorldModel(ScriptedBackend(scripted.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(scripted.reward), settings.reward),
    )
    # one worker: jobs run one after another in a thread, as a single `websynth worker` would run them
    queued: queue.Queue[str | None] = queue.Queue()

    def work() -> None:
        while (job_id := queued.get()) is not None:
            asyncio.run(run_job(job_id, env))

    worker = threading.Thread(target=work, daemon=True)
    worker.start()

    app = create_app(
        settings, service=JobService(sessions, settings, lambda job_id, _message_id: queued.put(job_id))
    )
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "the search API did not start"
        time.sleep(0.02)
    try:
        yield Api(f"http://127.0.0.1:{sock.getsockname()[1]}", TOKEN, settings)
    finally:
        queued.put(None)
        worker.join(timeout=120)
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()
