"""The reward judge down during extraction: reflections wait and retry; what still fails is noted.

Jobs are submitted over REST and run by a Celery worker process on Postgres, Redis and RabbitMQ
(``fault_stack``), against the three scripted model services over HTTP, the reward service behind
a fault that answers 503 to ``reflect`` calls.
A short outage costs no trajectory (the same trajectories as a run without it); an outage that
outlasts the retries leaves the job ``succeeded`` with a note that counts the missing
reflections, never a silent shortfall.
"""

from __future__ import annotations

from collections.abc import Callable

from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.reward.role import Reward
from tests.search_service.harness import MODEL_TOKEN, FakeRestartingService, Stack
from tests.search_service.scripted_site import OBJECTIVE, Script, Site

JOBS = 2  # submitted together, run one after the other by one worker process


def run(fault_stack: Callable[..., Stack], site: Site, down: range) -> list[tuple[dict, list[str]]]:
    """``JOBS`` same-seed jobs through the API and a worker, the reward service answering 503 to
    the ``reflect`` requests numbered in ``down``; each job's record and trajectory kinds."""
    reward_settings = Settings(_env_file=None).reward.model_copy(update={"auth_token": MODEL_TOKEN})
    reward = Reward(ScriptedBackend(Script(site).reward), reward_settings)
    flaky = FakeRestartingService(create_app("reward", reward, reward_settings), down, "/v1/reflect")
    server = LocalServer(flaky).start()
    try:
        stack = fault_stack(
            Script(site), services={"reward": server.url}, outage_backoff_s=0.05, outage_retries=2
        )
        stack.start_worker()
        body = dict(
            objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=12, seed=3
        )
        ids = [stack.submit(**body)["id"] for _ in range(JOBS)]
        out = []
        for job_id in ids:
            detail = stack.wait(job_id, timeout=120)
            items = stack.api.get(f"/v1/jobs/{job_id}/trajectories").json()["items"]
            out.append((detail, [t["kind"] for t in items]))
        return out
    finally:
        server.stop()


def incomplete(job: dict) -> list[str]:
    """The job's notes that report an extraction shortfall (every job also notes what extraction did)."""
    return [n for n in job["notes"] if n.startswith("extraction incomplete")]


def test_reflections_retry_through_a_short_outage_and_a_long_one_is_counted_on_the_job(
    fault_stack: Callable[..., Stack], site: Site
) -> None:
    clean = run(fault_stack, site, range(0))
    clean_kinds = clean[0][1]
    for job, kinds in clean:
        assert job["status"] == "succeeded" and "rollback" in kinds and incomplete(job) == []
        assert kinds == clean_kinds  # same seed, same trajectories

    # The first reflect requests fail, then the service is back: the retries recover all of them.
    for job, kinds in run(fault_stack, site, range(1, 4)):
        assert job["status"] == "succeeded" and kinds == clean_kinds and incomplete(job) == []

    # The judge never answers a reflection: valuable trajectories are kept, the shortfall is named.
    missing = clean_kinds.count("rollback")
    assert missing > 0
    for job, kinds in run(fault_stack, site, range(1, 10_000)):
        assert job["status"] == "succeeded"
        assert kinds == [k for k in clean_kinds if k == "valuable"]
        (note,) = incomplete(job)
        assert f"extraction incomplete: {missing} rollback reflections failed after 2 retries" in note
