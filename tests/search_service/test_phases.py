"""A job shows what it is doing (issue 12): its phase on the REST job advances through its values
while a slow model works, with the time in the phase and the last model call's outcome; a model
call that times out fails the job as a timeout of that role, with the limit and how to raise it.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.environment import job_environment, local_environment, memory_page_cache
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate, PhaseView
from services.world_model.role import WorldModel
from tests.search_service.harness import MODEL_TOKEN, FakeRestartingService, model_services
from tests.search_service.scripted_site import OBJECTIVE, Script, Site


class SlowScriptedBackend(ScriptedBackend):
    """The scripted backend, taking ``delay_s`` per call as a slow CPU model does (and counting
    the calls that were cancelled before they finished)."""

    def __init__(self, reply: Any, delay_s: float) -> None:
        super().__init__(reply)
        self.delay_s = delay_s
        self.cancelled = 0

    async def generate(self, messages, **kwargs):  # type: ignore[no-untyped-def]
        try:
            await asyncio.sleep(self.delay_s)
        except asyncio.CancelledError:
            self.cancelled += 1
            raise
        generation = await super().generate(messages, **kwargs)
        generation.latency_s += self.delay_s  # what a slow backend reports as its time
        return generation


def run_watched(
    service: JobService,
    job_id: str,
    env: Any,
    every: Callable[[PhaseView], None] = lambda _phase: None,
) -> tuple[Any, list[dict[str, Any]]]:
    """Run the job while polling its phase as a user polling ``GET /v1/jobs/{id}`` does: each
    phase seen (a new one by its start time) with its latest ``for_s``, and the last one written
    (the poller may stop before it). ``every`` sees each polled phase."""
    seen: list[dict[str, Any]] = []
    done = threading.Event()

    def record(phase: PhaseView | None) -> None:
        if phase is None:
            return
        if not seen or seen[-1]["since"] != phase.since:
            seen.append(phase.model_dump())
        else:
            seen[-1]["for_s"] = phase.for_s

    def watch() -> None:
        while not done.is_set():
            phase = service.get(job_id).progress.phase
            record(phase)
            if phase is not None:
                every(phase)
            time.sleep(0.02)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        result = asyncio.run(run_job(job_id, env))
    finally:
        done.set()
        watcher.join()
    record(service.get(job_id).progress.phase)
    return result, seen


def _database(tmp_path: Path) -> tuple[str, Any]:
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    upgrade(url)
    return url, session_factory(make_engine(url))


def test_the_phase_advances_through_its_values_while_a_slow_model_works(tmp_path: Path, site: Site) -> None:
    url, sessions = _database(tmp_path)
    settings = Settings(_env_file=None, database_url=url)
    settings.world_model.llm.max_tokens = 100_000
    script = Script(site)
    delay = 0.4
    env = local_environment(
        settings, sessions,
        policy=Policy(SlowScriptedBackend(script.policy, delay), settings.policy),
        world_model=WorldModel(SlowScriptedBackend(script.world_model, delay), settings.world_model),
        reward=Reward(SlowScriptedBackend(script.reward, delay), settings.reward),
    )  # fmt: skip
    env.extract = False
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    job = service.submit(
        JobCreate(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page,
                  iterations=2, parallel=1, seed=3)
    )  # fmt: skip
    result, seen = run_watched(service, job.id, env)
    assert result.status == "succeeded"
    names = [p["name"] for p in seen]
    # every slow phase of both iterations, in order; the health checks and a commit take
    # milliseconds here, so the display (the latest phase wins) may skip them; the job ends committing
    assert names[-1] == "committing", names
    slow = [name for name in names[:-1] if name not in ("waiting", "committing")]
    assert slow == ["proposing", "predicting", "scoring"] * 2, names
    details = {p["name"]: p["detail"] for p in seen}
    proposing = [p["detail"] for p in seen if p["name"] == "proposing"]
    assert proposing == ["1 leaf at depth 0", "1 leaf at depth 1"]
    assert details["predicting"].endswith(" pages") and details["scoring"].endswith(" children")
    # each model phase lasted about one slow call, and the display said so while it lasted
    assert max(p["for_s"] or 0 for p in seen if p["name"] == "proposing") >= delay / 2
    # the last model call's outcome rides along: after the policy, during predicting, it is the policy's
    predicting = next(p for p in seen if p["name"] == "predicting")
    assert predicting["last_call"]["role"] == "policy" and predicting["last_call"]["outcome"] == "ok"
    assert predicting["last_call"]["latency_s"] >= delay
    final = service.get(job.id).progress.phase
    assert final is not None and final.name == "committing" and final.last_call.role == "reward"


def test_an_outage_shows_backing_off_with_the_rerun_and_its_time(tmp_path: Path, site: Site) -> None:
    url, sessions = _database(tmp_path)
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        policy_settings = Settings(_env_file=None).policy.model_copy(update={"auth_token": MODEL_TOKEN})
        policy = Policy(ScriptedBackend(Script(site).policy), policy_settings)
        # the client's own 2 retries: 3 refused requests make one outage of the search
        restarting = FakeRestartingService(create_app("policy", policy, policy_settings), range(1, 4))
        server = LocalServer(restarting).start()
        stack.callback(server.stop)
        settings = Settings(
            _env_file=None,
            database_url=url,
            policy={"url": server.url, "auth_token": MODEL_TOKEN},
            world_model={"url": urls["world_model"], "auth_token": MODEL_TOKEN},
            reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
            search={"outage_backoff_s": 1.5, "outage_retries": 3},
        )
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        env.extract = False
        service = JobService(sessions, settings, enqueue=lambda *_: None)
        job = service.submit(
            JobCreate(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page,
                      iterations=1, parallel=1)
        )  # fmt: skip
        result, seen = run_watched(service, job.id, env)
    assert result.status == "succeeded"
    backing = [p for p in seen if p["name"] == "backing_off"]
    assert len(backing) == 1, [p["name"] for p in seen]
    off = backing[0]
    assert (off["rerun"], off["of"]) == (1, 3)
    assert off["detail"].startswith("rerun 1 of 3 at ") and "policy service was unavailable" in off["detail"]
    assert 1.0 <= (off["until"] - off["since"]).total_seconds() <= 2.0
    assert off["last_call"]["role"] == "policy" and off["last_call"]["outcome"] == "error"
    after = [p["name"] for p in seen[seen.index(off) + 1 :]]
    # then the rerun searched on (its stages take milliseconds here: the display may skip some)
    assert after and set(after) <= {"waiting", "proposing", "predicting", "scoring", "committing"}, after


def test_a_policy_call_past_its_limit_fails_the_job_as_a_timeout_with_the_limit(
    tmp_path: Path, site: Site
) -> None:
    """The job's own policy_timeout_s is the worker's wait; the call is cancelled on the service
    (the worker closed the connection), not re-sent, and the job says which limit to raise."""
    url, sessions = _database(tmp_path)
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        policy_settings = Settings(_env_file=None).policy.model_copy(update={"auth_token": MODEL_TOKEN})
        slow = SlowScriptedBackend(Script(site).policy, 30.0)
        server = LocalServer(create_app("policy", Policy(slow, policy_settings), policy_settings)).start()
        stack.callback(server.stop)
        settings = Settings(
            _env_file=None,
            database_url=url,
            policy={"url": server.url, "auth_token": MODEL_TOKEN},
            world_model={"url": urls["world_model"], "auth_token": MODEL_TOKEN},
            reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
            search={"outage_backoff_s": 0.05, "outage_retries": 3},
        )
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        service = JobService(sessions, settings, enqueue=lambda *_: None)
        job = service.submit(
            JobCreate(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page,
                      iterations=3, policy_timeout_s=0.5)
        )  # fmt: skip
        started = time.monotonic()
        result = asyncio.run(run_job(job.id, env))
        took = time.monotonic() - started
        deadline = time.monotonic() + 5
        while slow.cancelled < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert slow.cancelled == 1  # the service stopped the model call when the worker gave up
    detail = service.get(job.id)
    assert (result.status, detail.status) == ("failed", "failed")
    assert took < 10  # one wait of 0.5 s, no reruns of the 30 s call
    error = detail.error or ""
    assert error.startswith("the policy service timed out: no answer from"), error
    assert "within 0.5 s" in error and "unavailable" not in error
    assert "policy_timeout_s" in error and "WEBSYNTH_POLICY__LLM__TIMEOUT_S" in error
    assert detail.progress.phase is not None and detail.progress.phase.last_call.error


def test_a_job_waiting_for_a_service_says_which_until_it_answers(tmp_path: Path, site: Site) -> None:
    url, sessions = _database(tmp_path)
    with ExitStack() as stack:
        urls = model_services(Script(site), stack)
        base = Settings(_env_file=None)
        world_settings = base.world_model.model_copy(update={"auth_token": MODEL_TOKEN})
        world_settings.llm.max_tokens = 100_000
        role = WorldModel(ScriptedBackend(Script(site).world_model), world_settings)
        late = LocalServer(create_app("world_model", role, world_settings))  # bound, not listening yet
        stack.callback(late.stop)
        settings = Settings(
            _env_file=None,
            database_url=url,
            policy={"url": urls["policy"], "auth_token": MODEL_TOKEN},
            world_model={"url": late.url, "auth_token": MODEL_TOKEN},
            reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
            search={"service_wait_s": 60},
        )
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        env.extract = False
        service = JobService(sessions, settings, enqueue=lambda *_: None)
        job = service.submit(
            JobCreate(objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=1)
        )
        details: list[tuple[str, str]] = []

        def every(phase: PhaseView) -> None:  # the waiting phase keeps its start as its detail changes
            if not details or details[-1] != (phase.name, phase.detail):
                details.append((phase.name, phase.detail))
                if phase.name == "waiting" and "world model" in phase.detail and not late.server.started:
                    late.start()  # the "restart" ends once the job was seen waiting for it

        result, seen = run_watched(service, job.id, env, every)
        final = seen[-1]
    assert result.status == "succeeded"
    waiting = [detail for name, detail in details if name == "waiting"]
    named = [d for d in waiting if f"the world model service at {late.url} does not answer" in d]
    assert named and "up to " in named[0], details
    assert "policy service" not in named[0] and "reward service" not in named[0]
    assert final["name"] == "committing"  # then it searched
