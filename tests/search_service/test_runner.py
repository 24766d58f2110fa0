"""The runner (run_job) against model services that are down, come back, restart mid-job or refuse its
token: the job waits, reruns the batch with the tree untouched, or fails naming what to fix.

The outage and service-wait paths run as production runs them: submitted over REST, run by a
Celery worker process, on Postgres, Redis and RabbitMQ (``make_stack``); the flaky or late model
service is the test's own server, named to the stack with ``services=``.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import pytest
from sqlalchemy import func, select

from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm import LLMRequestError
from common.llm.scripted import ScriptedBackend
from common.prompts import COMPARE
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.environment import job_environment, local_environment, memory_page_cache
from services.search.jobs import JobService, ModelCall
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel
from tests.search_service.harness import (
    MODEL_TOKEN,
    FakeRestartingService,
    Stack,
    model_services,
)
from tests.search_service.scripted_site import OBJECTIVE, Script, Site

NODE_FIELDS = (
    "id",
    "parent_id",
    "action",
    "url",
    "value",
    "visits",
    "terminal_reason",
    "unexpandable_reason",
)


def _tree(stack: Stack, job_id: str) -> list[tuple]:
    nodes = stack.api.get(f"/v1/jobs/{job_id}/tree").json()["nodes"]
    return [tuple(n[f] for f in NODE_FIELDS) for n in nodes]


def _rerun(make_stack: Callable[..., Stack], site: Site, down: range) -> tuple[dict, list[tuple], int]:
    """A job through the API and a worker process, its policy service answering 503 to the
    requests numbered in ``down``."""
    policy_settings = Settings(_env_file=None).policy.model_copy(update={"auth_token": MODEL_TOKEN})
    policy = Policy(ScriptedBackend(Script(site).policy), policy_settings)
    flaky = FakeRestartingService(create_app("policy", policy, policy_settings), down)
    server = LocalServer(flaky).start()
    try:
        stack = make_stack(
            Script(site), services={"policy": server.url}, outage_backoff_s=0.05, outage_retries=3
        )
        stack.start_worker()
        job = stack.submit(
            objective=OBJECTIVE,
            start_url=site.root_url,
            observation=site.root_page,
            iterations=6,
            seed=4,
            parallel=1,  # one call per batch: the request count below is exact (W = 4: test_parallel)
        )
        done = stack.wait(job["id"], timeout=120)
        return done, _tree(stack, job["id"]), flaky.calls
    finally:
        server.stop()


def test_an_unavailable_policy_mid_job_reruns_the_iteration_and_gives_the_same_tree(
    make_stack: Callable[..., Stack], site: Site
) -> None:
    clean, clean_nodes, clean_calls = _rerun(make_stack, site, range(0))
    # the 3rd iteration's propose call fails with all of the client's own retries (3 requests)
    flaky, flaky_nodes, flaky_calls = _rerun(make_stack, site, range(3, 6))
    assert clean["status"] == flaky["status"] == "succeeded"
    assert flaky_nodes == clean_nodes  # no node closed as unexpandable by the outage
    assert all(node[-1] is None for node in flaky_nodes) and len(flaky_nodes) > 6
    assert flaky_calls == clean_calls + 3
    assert flaky["progress"]["iterations"] == clean["progress"]["iterations"] == 6


def _closed_port_url() -> str:
    """A loopback URL nothing listens on (the port was free a moment ago and is closed again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


def test_job_with_world_model_down_fails_naming_it_and_its_command(
    make_stack: Callable[..., Stack], site: Site
) -> None:
    down = _closed_port_url()
    stack = make_stack(Script(site), services={"world_model": down}, service_wait_s=0)
    stack.start_worker()
    job = stack.submit(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=3)
    detail = stack.wait(job["id"], timeout=60)
    assert detail["status"] == "failed"
    assert detail["progress"]["iterations"] == 0 and detail["progress"]["nodes"] == 1
    assert detail["error"].startswith(f"the world model service at {down} does not answer")
    assert (
        "`websynth serve world-model`" in detail["error"] and "WEBSYNTH_WORLD_MODEL__URL" in detail["error"]
    )
    assert "policy service" not in detail["error"] and "reward service" not in detail["error"]


def test_a_world_model_that_comes_back_during_the_wait_is_waited_for(
    make_stack: Callable[..., Stack], site: Site
) -> None:
    base = Settings(_env_file=None)
    world_settings = base.world_model.model_copy(update={"auth_token": MODEL_TOKEN})
    world_settings.llm.max_tokens = 100_000
    role = WorldModel(ScriptedBackend(Script(site).world_model), world_settings)
    # bound but not listening: connections are refused until the "restart" finishes
    late = LocalServer(create_app("world_model", role, world_settings))
    try:
        stack = make_stack(Script(site), services={"world_model": late.url}, service_wait_s=60)
        stack.start_worker()
        job = stack.submit(
            objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=3
        )

        def waits_for_the_world_model(j: dict) -> bool:
            phase = j["progress"]["phase"]
            assert j["status"] in ("queued", "running"), j  # it waits; it does not fail
            return phase is not None and phase["name"] == "waiting" and "world model" in phase["detail"]

        # past the client's own retries, the worker's job says it waits: then the "restart" finishes
        stack.wait(job["id"], until=waits_for_the_world_model, timeout=60)
        late.start()
        detail = stack.wait(job["id"], timeout=60)
    finally:
        late.stop()
    assert detail["status"] == "succeeded"
    assert detail["progress"]["iterations"] == 3 and detail["progress"]["nodes"] > 1
    assert detail["progress"]["cache_misses"] > 0  # the pages went through Redis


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
        service = JobService(sessions, settings, enqueue=lambda *_: None)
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


def test_runner_without_celery_on_sqlite_with_in_process_roles(tmp_path: Path, site: Site) -> None:
    """The embedded path: the same runner over SQLite, the roles in process and the memory cache."""
    url = f"sqlite:///{tmp_path / 'demo.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    settings = Settings(database_url=url)
    settings.world_model.llm.max_tokens = 100_000
    script = Script(site)
    env = local_environment(
        settings, sessions,
        policy=Policy(ScriptedBackend(script.policy), settings.policy),
        world_model=WorldModel(ScriptedBackend(script.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(script.reward), settings.reward),
    )  # fmt: skip
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    job = service.submit(
        JobCreate(
            objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=6, seed=2
        )
    )
    result = asyncio.run(run_job(job.id, env))
    assert (result.status, result.stop_reason, result.iterations_run) == ("succeeded", "iterations", 6)
    detail = service.get(job.id)
    assert detail.progress.nodes == len(service.tree(job.id).nodes) == result.new_nodes + 1
    # W = 4: one commit per batch (1, 2, 3 selections here), its model calls filed under its start
    with sessions() as s:
        filed = set(s.scalars(select(ModelCall.iteration).where(ModelCall.job_id == job.id)))
        closing = s.scalar(
            select(func.count()).where(
                ModelCall.job_id == job.id, ModelCall.role == "policy", ModelCall.iteration.is_(None)
            )
        )
    # None: extraction's reflections and closing-step policy calls (one per valuable target without stop)
    assert result.batches == 3 and filed == {0, 1, 3, None}
    valuable = [t for t in service.trajectories(job.id).items if t.kind == "valuable"]
    assert detail.cost.by_role["policy"].calls == 6 + closing and 0 < closing <= len(valuable)
    assert detail.progress.trajectories == len(service.trajectories(job.id).items) > 0
    again = asyncio.run(run_job(job.id, env))  # a duplicate delivery of a finished job does nothing
    assert again.status == "succeeded" and again.iterations_run == 0
    assert service.get(job.id).attempts == 1


class FakeNoContinuationBackend(ScriptedBackend):
    """A backend that, like an OpenAI server without vLLM's chat extras, cannot continue a reply."""

    async def generate(self, messages, *, continue_final_message=False, **kwargs):
        if continue_final_message:
            raise LLMRequestError("HTTP 400: unknown field continue_final_message")
        return await super().generate(messages, **kwargs)


def _local_job(tmp_path: Path, site: Site, name: str, world_backend=None, **knobs) -> tuple[JobService, str]:
    url = f"sqlite:///{tmp_path / f'{name}.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    settings = Settings(_env_file=None, database_url=url)
    settings.world_model.llm.max_tokens = 100_000
    script = Script(site)
    env = local_environment(
        settings,
        sessions,
        policy=Policy(ScriptedBackend(script.policy), settings.policy),
        world_model=WorldModel(world_backend or ScriptedBackend(script.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(script.reward), settings.reward),
    )
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    request = JobCreate(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, **knobs)
    job = service.submit(request)
    assert asyncio.run(run_job(job.id, env)).status == "succeeded"
    return service, job.id


def _nodes(service: JobService, job_id: str) -> list[tuple]:
    return [(n.id, n.parent_id, n.action, n.url, n.observation, n.value) for n in service.tree(job_id).nodes]


def test_a_url_first_job_records_its_world_model_calls_by_phase_and_builds_the_same_tree(
    tmp_path: Path, site: Site
) -> None:
    knobs = {"iterations": 12, "seed": 3}
    one, one_id = _local_job(tmp_path, site, "one", url_first=False, **knobs)
    two, two_id = _local_job(tmp_path, site, "two", url_first=True, **knobs)
    assert _nodes(two, two_id) == _nodes(one, one_id)
    plain, first = one.get(one_id), two.get(two_id)
    assert set(plain.cost.world_model_by_phase) == {"full"}
    phases = first.cost.world_model_by_phase
    assert (
        set(phases) == {"url", "page"}
        and phases["url"].calls == plain.cost.world_model_by_phase["full"].calls
    )
    assert phases["page"].calls == phases["url"].calls - first.progress.cache_saved
    assert first.progress.cache_saved > 0 and plain.progress.cache_saved == 0
    assert (
        first.cost.by_role["world_model"].completion_tokens
        < plain.cost.by_role["world_model"].completion_tokens
    )


def test_a_world_model_that_cannot_continue_a_reply_falls_back_to_one_call_and_the_job_says_so(
    tmp_path: Path, site: Site
) -> None:
    knobs = {"iterations": 8, "seed": 3}
    one, one_id = _local_job(tmp_path, site, "one", url_first=False, **knobs)
    backend = FakeNoContinuationBackend(Script(site).world_model)
    job, job_id = _local_job(tmp_path, site, "fallback", world_backend=backend, url_first=True, **knobs)
    assert _nodes(job, job_id) == _nodes(one, one_id)
    detail = job.get(job_id)
    (note,) = [n for n in detail.notes if not n.startswith("extraction:")]
    assert "could not continue a reply" in note and "unknown field continue_final_message" in note
    assert set(detail.cost.world_model_by_phase) == {"url", "page", "full"}  # one phase after the first


def test_a_judge_comparer_job_asks_the_reward_service_and_counts_its_merges(
    tmp_path: Path, site: Site
) -> None:
    """``comparer: judge``: pruning asks the reward role's compare verb (a scripted judge that calls
    two actions redundant when they are the same kind of action on one element); the calls are
    the job's model calls of role compare, and the job's note counts them and the merges."""
    url = f"sqlite:///{tmp_path / 'judge.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    settings = Settings(_env_file=None, database_url=url)
    settings.world_model.llm.max_tokens = 100_000
    script = Script(site)
    asked: list[str] = []

    def judge(messages, *, n, seed, temperature):
        if messages[0]["content"] != COMPARE.system:
            return script.reward(messages, n=n, seed=seed, temperature=temperature)
        user = messages[1]["content"]
        a, b = (user.split(f"ACTION {x}:\n", 1)[1].split("\n", 1)[0] for x in "AB")
        asked.append(f"{a} | {b}")
        same = a.split(" [", 1)[0] == b.split(" [", 1)[0] and a.split("]", 1)[0] == b.split("]", 1)[0]
        return [f"Reason: compared.\nRedundant: {'yes' if same else 'no'}"] * n

    env = local_environment(
        settings, sessions,
        policy=Policy(ScriptedBackend(script.policy), settings.policy),
        world_model=WorldModel(ScriptedBackend(script.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(judge), settings.reward),
    )  # fmt: skip
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    request = JobCreate(
        objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=8, seed=1,
        comparer="judge",
    )  # fmt: skip
    job = service.submit(request)
    assert asyncio.run(run_job(job.id, env)).status == "succeeded"
    detail = service.get(job.id)
    calls = detail.cost.by_role["compare"].calls
    assert calls == len(asked) > 0 and detail.cost.by_role["compare"].failures == 0
    [note] = [n for n in detail.notes if n.startswith("extraction:")]
    assert f"(the reward judge ({calls} compare calls))" in note
    assert "pruning merged" in note
