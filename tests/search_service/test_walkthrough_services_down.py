"""A job whose model service stays down fails, saying which service and how to start it; one that comes
back within ``search.service_wait_s`` (a restart) is waited for.

Found by following the README: with the world model not started, a job "succeeded" (stop:
exhausted) with one node, every prediction a recorded failure and nothing in the error field.
"""

from __future__ import annotations

import asyncio
import socket
import threading
from contextlib import ExitStack
from pathlib import Path

from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.search.environment import job_environment, memory_page_cache
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel
from tests.search_service.harness import MODEL_TOKEN, model_services
from tests.search_service.scripted_site import OBJECTIVE, Script, Site


def _closed_port_url() -> str:
    """A loopback URL nothing listens on (the port was free a moment ago and is closed again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


def test_job_with_world_model_down_fails_naming_it_and_its_command(tmp_path: Path, site: Site) -> None:
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    down = _closed_port_url()
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        settings = Settings(
            _env_file=None,
            database_url=url,
            policy={"url": urls["policy"], "auth_token": MODEL_TOKEN},
            world_model={"url": down, "auth_token": MODEL_TOKEN},
            reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
            search={"service_wait_s": 0},
        )
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        service = JobService(sessions, settings, enqueue=lambda _job_id: None)
        request = JobCreate(
            objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=3
        )
        job = service.submit(request)
        result = asyncio.run(run_job(job.id, env))

    detail = service.get(job.id)
    assert (result.status, detail.status) == ("failed", "failed")
    assert detail.progress.iterations == 0 and detail.progress.nodes == 1
    assert detail.error.startswith(f"the world model service at {down} does not answer")
    assert "`websynth serve world-model`" in detail.error and "WEBSYNTH_WORLD_MODEL__URL" in detail.error
    assert "policy service" not in detail.error and "reward service" not in detail.error


def test_a_world_model_that_comes_back_during_the_wait_is_waited_for(tmp_path: Path, site: Site) -> None:
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        base = Settings(_env_file=None)
        world_settings = base.world_model.model_copy(update={"auth_token": MODEL_TOKEN})
        world_settings.llm.max_tokens = 100_000
        role = WorldModel(ScriptedBackend(Script(site).world_model), world_settings)
        # bound but not listening: connections are refused until the "restart" finishes
        late = LocalServer(create_app("world_model", role, world_settings))
        stack.callback(late.stop)
        timer = threading.Timer(4.0, late.start)  # past the client's own retries (~1.5 s)
        timer.start()
        stack.callback(timer.cancel)
        settings = Settings(
            _env_file=None,
            database_url=url,
            policy={"url": urls["policy"], "auth_token": MODEL_TOKEN},
            world_model={"url": late.url, "auth_token": MODEL_TOKEN},
            reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
            search={"service_wait_s": 60},
        )
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        service = JobService(sessions, settings, enqueue=lambda _job_id: None)
        request = JobCreate(
            objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=3
        )
        job = service.submit(request)
        result = asyncio.run(run_job(job.id, env))
        assert late.server.started  # the job ran only once the world model answered

    detail = service.get(job.id)
    assert (result.status, detail.status) == ("succeeded", "succeeded")
    assert detail.progress.iterations == 3 and detail.progress.nodes > 1
