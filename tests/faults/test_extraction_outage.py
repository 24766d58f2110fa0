"""The reward judge down during extraction: reflections wait and retry; what still fails is noted.

The job runs on a Postgres database of its own (``create_database``) against the three scripted
model services over HTTP, the reward service behind a fault that answers 503 to ``reflect`` calls.
A short outage costs no trajectory (the same trajectories as a run without it); an outage that
outlasts the retries leaves the job ``succeeded`` with a note that counts the missing
reflections, never a silent shortfall.
"""

from __future__ import annotations

import asyncio
from contextlib import ExitStack

from common.db import make_engine, session_factory
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.reward.role import Reward
from services.search.environment import job_environment, memory_page_cache
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from tests.search_service.databases import create_database, drop_database
from tests.search_service.harness import MODEL_TOKEN, FakeRestartingService, model_services
from tests.search_service.scripted_site import OBJECTIVE, Script, Site


def run(site: Site, down: range) -> tuple[dict, list[str]]:
    url = create_database()
    try:
        engine = make_engine(url)
        sessions = session_factory(engine)
        with ExitStack() as stack:
            urls = model_services(Script(site), stack)
            reward_settings = Settings(_env_file=None).reward.model_copy(update={"auth_token": MODEL_TOKEN})
            reward = Reward(ScriptedBackend(Script(site).reward), reward_settings)
            flaky = FakeRestartingService(create_app("reward", reward, reward_settings), down, "/v1/reflect")
            server = LocalServer(flaky).start()
            stack.callback(server.stop)
            settings = Settings(
                _env_file=None,
                database_url=url,
                policy={"url": urls["policy"], "auth_token": MODEL_TOKEN},
                world_model={"url": urls["world_model"], "auth_token": MODEL_TOKEN},
                reward={"url": server.url, "auth_token": MODEL_TOKEN},
                search={"outage_backoff_s": 0.05, "outage_retries": 2},
            )
            service = JobService(sessions, settings, enqueue=lambda *_: None)
            job = service.submit(
                JobCreate(
                    objective=OBJECTIVE,
                    start_url=site.root_url,
                    observation=site.root_page,
                    iterations=12,
                    seed=3,
                )
            )
            env = job_environment(settings, sessions, open_cache=memory_page_cache)
            asyncio.run(run_job(job.id, env))
            detail = service.get(job.id).model_dump()
            kinds = [t.kind for t in service.trajectories(job.id).items]
        engine.dispose()
        return detail, kinds
    finally:
        drop_database(url)


def incomplete(job: dict) -> list[str]:
    """The job's notes that report an extraction shortfall (every job also notes what extraction did)."""
    return [n for n in job["notes"] if n.startswith("extraction incomplete")]


def test_reflections_retry_through_a_short_outage_and_a_long_one_is_counted_on_the_job(site: Site) -> None:
    clean, clean_kinds = run(site, range(0))
    assert clean["status"] == "succeeded" and "rollback" in clean_kinds and incomplete(clean) == []

    # Every client request to reflect fails once, then works: the retries recover all of them.
    short, short_kinds = run(site, range(1, 4))
    assert short["status"] == "succeeded" and short_kinds == clean_kinds and incomplete(short) == []

    # The judge never answers a reflection: valuable trajectories are kept, the shortfall is named.
    down, down_kinds = run(site, range(1, 10_000))
    assert down["status"] == "succeeded"
    assert down_kinds == [k for k in clean_kinds if k == "valuable"]
    missing = clean_kinds.count("rollback")
    assert missing > 0
    (note,) = [n for n in down["notes"] if n.startswith("extraction incomplete")]
    assert "rollback reflections failed after 2 retries" in note
