"""A job whose model service refuses the worker's token fails at once and says which setting to fix.

Found by following the README: with WEBSYNTH_POLICY__AUTH_TOKEN wrong on the worker, every policy
call was a recorded 401 and the job "succeeded" with an exhausted one-node tree.
"""

from __future__ import annotations

import asyncio
from contextlib import ExitStack
from pathlib import Path

import pytest

from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.settings import Settings
from services.search.environment import job_environment, memory_page_cache
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from tests.search_service.harness import MODEL_TOKEN, model_services
from tests.search_service.scripted_site import OBJECTIVE, Script, Site


@pytest.mark.parametrize(("role", "setting"), [("policy", "POLICY"), ("world_model", "WORLD_MODEL"),
                                               ("reward", "REWARD")])  # fmt: skip
def test_a_refused_model_token_fails_the_job_naming_the_setting(
    tmp_path: Path, site: Site, role: str, setting: str
) -> None:
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        sections = {r: {"url": urls[r], "auth_token": MODEL_TOKEN} for r in urls}
        sections[role]["auth_token"] = "not-the-token"
        settings = Settings(_env_file=None, database_url=url, **sections)
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        service = JobService(sessions, settings, enqueue=lambda _job_id: None)
        request = JobCreate(
            objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=3
        )
        job = service.submit(request)
        result = asyncio.run(run_job(job.id, env))

    detail = service.get(job.id)
    assert (result.status, detail.status) == ("failed", "failed"), detail.error
    name = role.replace("_", " ")
    assert detail.error.startswith(f"the {name} service at {urls[role]} refused the token")
    assert f"WEBSYNTH_{setting}__AUTH_TOKEN" in detail.error
