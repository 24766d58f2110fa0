"""``websynth show`` of a job that never got past its start page says why (the root's reason).

Found by following the README: with the policy misconfigured (a wrong model name behind the openai
backend, or a model that writes no valid action) the job "succeeded" with one node, and ``show``
printed only "(none: the search did not get past the start page)".
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from cli.client import _report_finished, stuck_reason
from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from example_site import load_site, scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.environment import local_environment
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel


def _no_action(messages: object, *, n: int, seed: int | None, temperature: float) -> list[str]:
    return ["I am not sure what to do here."] * n


def test_the_reason_the_root_was_not_expanded_is_what_show_prints(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    settings = Settings(_env_file=None, database_url=url)
    env = local_environment(
        settings,
        sessions,
        policy=Policy(ScriptedBackend(_no_action), settings.policy),
        world_model=WorldModel(ScriptedBackend(scripted.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(scripted.reward), settings.reward),
    )
    service = JobService(sessions, settings, enqueue=lambda _job_id: None)
    site = load_site()
    config = site.task_config()
    job = service.submit(JobCreate(objective=config["intent"], start_url=config["start_url"],
                                   observation=config["state"], iterations=3))  # fmt: skip
    asyncio.run(run_job(job.id, env))

    tree = service.tree(job.id).model_dump(mode="json")
    assert len(tree["nodes"]) == 1
    why = stuck_reason(tree)
    assert why is not None and why.startswith("no valid candidates")
    assert "malformed" in why, why


def test_a_tree_whose_root_was_expanded_has_no_stuck_reason() -> None:
    nodes = [
        {"id": 0, "parent_id": None, "unexpandable_reason": None},
        {"id": 1, "parent_id": 0, "unexpandable_reason": None},
    ]
    assert stuck_reason({"nodes": nodes}) is None
    assert stuck_reason({"nodes": []}) is None


def test_follow_flags_a_success_that_never_left_the_start_page(capsys: pytest.CaptureFixture[str]) -> None:
    stuck = {"id": "a" * 36, "status": "succeeded", "stop_reason": "exhausted", "error": None, "nodes": 1}
    fine = {"id": "b" * 36, "status": "succeeded", "stop_reason": "iterations", "error": None, "nodes": 40}
    _report_finished([stuck, fine])
    lines = " ".join(capsys.readouterr().out.split())
    assert f"job {'a' * 36}: succeeded (exhausted) but the search did not get past the start page" in lines
    assert "`websynth show JOB` says why" in lines
    assert lines.endswith(f"job {'b' * 36}: succeeded (iterations)")  # nothing added to a real search
