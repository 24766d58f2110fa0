"""The search's progress metrics read from the job table: two real runs of the example task on Postgres."""

from __future__ import annotations

import asyncio

import pytest
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.parser import text_string_to_metric_families
from sqlalchemy.orm import Session, sessionmaker

from common.db import make_engine, session_factory
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from example_site import load_site, scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.environment import local_environment
from services.search.job_metrics import JobMetrics
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel
from tests.search_service.databases import create_database, drop_database


def samples(registry: CollectorRegistry) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """Every sample as (name, sorted labels) -> value, parsed back from the exposition text."""
    text = generate_latest(registry).decode()
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


@pytest.fixture
def service(sessions: sessionmaker[Session]) -> JobService:
    return JobService(sessions, Settings(_env_file=None), enqueue=lambda *_: None)


def run_example(service: JobService, iterations: int) -> str:
    site = load_site()
    job = service.submit(
        JobCreate(
            objective=site.task.intent,
            start_url=site.task.start_url,
            observation=site.page(site.task.start_url).text,
            iterations=iterations,
        )
    )
    settings = service.settings
    env = local_environment(
        settings,
        service.sessions,
        policy=Policy(ScriptedBackend(scripted.policy), settings.policy),
        world_model=WorldModel(ScriptedBackend(scripted.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(scripted.reward), settings.reward),
    )
    assert asyncio.run(run_job(job.id, env)).status == "succeeded"
    return job.id


def test_the_counters_are_the_sums_of_the_job_rows_and_grow_with_each_job(service: JobService) -> None:
    registry = CollectorRegistry()
    registry.register(JobMetrics(service.sessions))
    empty = samples(registry)
    assert empty[("websynth_database_up", ())] == 1
    assert empty[("websynth_search_iterations_total", ())] == 0
    assert all(empty[("websynth_jobs", (("status", s),))] == 0 for s in ("queued", "running", "succeeded"))

    first = service.get(run_example(service, 4))
    page = "Tab 0 (current): X\n\n[1] RootWebArea 'X'"
    service.submit(JobCreate(objective="wait", start_url="http://x.test/", observation=page))
    after_one = samples(registry)
    assert after_one[("websynth_jobs", (("status", "succeeded"),))] == 1
    assert after_one[("websynth_jobs", (("status", "queued"),))] == 1
    assert after_one[("websynth_search_iterations_total", ())] == first.progress.iterations == 4
    assert after_one[("websynth_search_nodes_total", ())] == first.nodes  # a queued job has no root yet
    hits = after_one[("websynth_page_cache_lookups_total", (("result", "hit"),))]
    misses = after_one[("websynth_page_cache_lookups_total", (("result", "miss"),))]
    assert (hits, misses) == (first.progress.cache_hits, first.progress.cache_misses)
    prompt = after_one[("websynth_search_tokens_total", (("kind", "prompt"),))]
    assert prompt == first.cost.prompt_tokens > 0
    ok = after_one[("websynth_search_model_calls_total", (("outcome", "ok"),))]
    assert ok == first.cost.model_calls - first.cost.model_failures > 0
    assert after_one[("websynth_trajectories_total", ())] == first.progress.trajectories > 0

    second = service.get(run_example(service, 3))
    after_two = samples(registry)
    assert after_two[("websynth_search_iterations_total", ())] == 4 + second.progress.iterations
    assert after_two[("websynth_jobs", (("status", "succeeded"),))] == 2


def test_a_database_that_cannot_be_read_is_reported_not_raised() -> None:
    url = create_database(migrate=False)  # no tables: every query fails
    engine = make_engine(url)
    try:
        registry = CollectorRegistry()
        registry.register(JobMetrics(session_factory(engine)))
        found = samples(registry)
        assert found == {("websynth_database_up", ()): 0}
    finally:
        engine.dispose()
        drop_database(url)
