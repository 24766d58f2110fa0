"""A model service that is unavailable for a while mid-job: the iteration is rerun, not recorded as a
dead end, so a restart of vLLM behind the policy does not close branches of the tree for good."""

from __future__ import annotations

import asyncio
from contextlib import ExitStack
from pathlib import Path

from starlette.types import ASGIApp, Receive, Scope, Send

from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.policy.role import Policy
from services.search.environment import job_environment, memory_page_cache
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from tests.search_service.harness import MODEL_TOKEN, model_services
from tests.search_service.scripted_site import OBJECTIVE, Script, Site


class FakeRestartingService:
    """Answers 503 to the propose calls numbered in ``down`` (1-based), as a restarting server does."""

    def __init__(self, app: ASGIApp, down: range) -> None:
        self.app, self.down, self.calls = app, down, 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"].startswith("/v1/propose"):
            self.calls += 1
            if self.calls in self.down:
                body = b'{"detail": "restarting", "kind": "unavailable"}'
                headers = [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ]
                await send({"type": "http.response.start", "status": 503, "headers": headers})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)


def _run(tmp: Path, site: Site, down: range) -> tuple[dict, list[tuple], int]:
    url = f"sqlite:///{tmp / 'jobs.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        policy_settings = Settings(_env_file=None).policy.model_copy(update={"auth_token": MODEL_TOKEN})
        policy = Policy(ScriptedBackend(Script(site).policy), policy_settings)
        flaky = FakeRestartingService(create_app("policy", policy, policy_settings), down)
        server = LocalServer(flaky).start()
        stack.callback(server.stop)
        settings = Settings(
            _env_file=None,
            database_url=url,
            policy={"url": server.url, "auth_token": MODEL_TOKEN},
            world_model={"url": urls["world_model"], "auth_token": MODEL_TOKEN},
            reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
            search={"outage_backoff_s": 0.05, "outage_retries": 3},
        )
        service = JobService(sessions, settings, enqueue=lambda _job_id: None)
        job = service.submit(
            JobCreate(
                objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=6, seed=4
            )
        )
        asyncio.run(run_job(job.id, job_environment(settings, sessions, open_cache=memory_page_cache)))
        nodes = [
            (n.id, n.parent_id, n.action, n.url, n.value, n.visits, n.terminal_reason, n.unexpandable_reason)
            for n in service.tree(job.id).nodes
        ]
    return service.get(job.id).model_dump(), nodes, flaky.calls


def test_an_unavailable_policy_mid_job_reruns_the_iteration_and_gives_the_same_tree(
    tmp_path: Path, site: Site
):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    clean, clean_nodes, clean_calls = _run(tmp_path / "a", site, range(0))
    # the 3rd iteration's propose call fails with all of the client's own retries (3 requests)
    flaky, flaky_nodes, flaky_calls = _run(tmp_path / "b", site, range(3, 6))
    assert clean["status"] == flaky["status"] == "succeeded"
    assert flaky_nodes == clean_nodes  # no node closed as unexpandable by the outage
    assert all(node[-1] is None for node in flaky_nodes) and len(flaky_nodes) > 6
    assert flaky_calls == clean_calls + 3
    assert flaky["progress"]["iterations"] == clean["progress"]["iterations"] == 6
