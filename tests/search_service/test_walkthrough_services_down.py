"""A job whose model service is down fails at once and says which service and how to start it.

Found by following the README: with the world model not started, a job "succeeded" (stop:
exhausted) with one node, every prediction a recorded failure and nothing in the error field.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator
from contextlib import ExitStack, asynccontextmanager
from pathlib import Path
from typing import Any

from common.cache import MemoryPageCache
from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.settings import Settings
from services.search.jobs import JobService
from services.search.runner import http_environment, run_job
from services.search.schemas import JobCreate
from tests.search_service.harness import MODEL_TOKEN, model_services
from tests.search_service.scripted_site import OBJECTIVE, Script, Site


def _closed_port_url() -> str:
    """A loopback URL nothing listens on (the port was free a moment ago and is closed again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


@asynccontextmanager
async def _memory_cache(
    _settings: Settings, claim: Any, world_model_id: str
) -> AsyncIterator[MemoryPageCache]:
    yield MemoryPageCache(world_model_id=world_model_id, scope="job", job_id=claim.id)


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
        )
        env = http_environment(settings, sessions, open_cache=_memory_cache)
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
