"""The collector on the example site, in real Chromium, writing to a fresh Postgres database."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from playwright.sync_api import Browser
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from browser_env import EnvConfig, StaticServer, hosts_of
from collection import CollectConfig, StepEvent, TransitionStore, collect, content_hash, load_jsonl
from common.actions import parse_action
from common.db import CollectionRun, Transition, make_engine, session_factory
from common.observation import parse_observation
from tests.browser.conftest import CheckedEnv

pytestmark = pytest.mark.browser

EPISODES, STEPS, SEED = 3, 5, 11


@pytest.fixture
def sessions(pg_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(pg_url)
    yield session_factory(engine)
    engine.dispose()


@pytest.fixture
def site_env(browser: Browser, site_server: StaticServer) -> Iterator[CheckedEnv]:
    env = CheckedEnv(browser, EnvConfig(allowed_hosts=hosts_of([site_server.base_url])))
    yield env
    env.close()


def expected_transitions(events: list[StepEvent]) -> set[str]:
    """The distinct transitions among the steps that ran, computed from what the browser showed."""
    return {
        content_hash(e.before.url, e.before.text, e.action, e.result.snapshot.url, e.result.snapshot.text)
        for e in events
        if e.result.ok
    }


def test_collector_stores_each_distinct_transition_once_and_counts_repeats(
    site_env: CheckedEnv, site_server: StaticServer, sessions: sessionmaker[Session]
) -> None:
    store = TransitionStore(sessions)
    config = CollectConfig(
        start_urls=(site_server.url("index.html"),), episodes=EPISODES, steps_per_episode=STEPS, seed=SEED
    )
    events: list[StepEvent] = []
    run_id, stats = collect(site_env, store, config, on_step=events.append)

    assert len(events) == stats.steps == EPISODES * STEPS
    assert [(e.episode, e.step) for e in events] == [(i, j) for i in range(EPISODES) for j in range(STEPS)]
    distinct = expected_transitions(events)
    assert stats.failed == sum(not e.result.ok for e in events)
    assert stats.stored == len(distinct) == store.count(run_id) == store.count()
    assert stats.stored + stats.duplicates + stats.failed == stats.steps
    assert len({e.result.snapshot.url for e in events}) > 1  # the exploration left the start page
    with sessions() as session:
        rows = session.execute(select(Transition).order_by(Transition.id)).scalars().all()
        run = session.get(CollectionRun, run_id)
        assert run is not None and run.status == "succeeded" and run.finished_at is not None
        assert run.stats == stats.as_dict() and run.seed == SEED
    assert {r.content_hash for r in rows} == distinct
    assert sum(r.seen_count for r in rows) == stats.stored + stats.duplicates
    for row in rows:
        assert row.run_id == run_id and 0 <= row.episode_index < EPISODES and 0 <= row.step_index < STEPS
        assert row.start_url == site_server.url("index.html")
        assert row.url_before.startswith(site_server.base_url) and row.url_after.startswith(
            site_server.base_url
        )
        assert parse_observation(row.observation_before).render() == row.observation_before
        assert parse_observation(row.observation_after).elements
        assert str(parse_action(row.action)) == row.action
        assert row.duration_s > 0 and row.screenshot_before is None and row.created_at is not None

    # The same seed explores the same way: every transition is a repeat, none is stored again.
    again_id, again = collect(site_env, store, config)
    assert again_id != run_id
    assert (again.stored, again.duplicates, again.failed) == (
        0,
        stats.stored + stats.duplicates,
        stats.failed,
    )
    with sessions() as session:
        assert session.execute(select(func.count()).select_from(Transition)).scalar_one() == stats.stored
        total_seen = session.execute(select(func.sum(Transition.seen_count))).scalar_one()
        assert total_seen == 2 * (stats.stored + stats.duplicates)

    # ...and another seed explores another way: its first episode takes other actions.
    other: list[StepEvent] = []
    collect(site_env, store, replace(config, episodes=1, seed=SEED + 1), on_step=other.append)
    assert [e.action for e in other] != [e.action for e in events[:STEPS]]


def test_export_writes_jsonl_that_reloads_to_the_stored_rows(
    browser: Browser, site_server: StaticServer, sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    store = TransitionStore(sessions)
    env = CheckedEnv(browser, EnvConfig(allowed_hosts=hosts_of([site_server.base_url]), screenshots=True))
    config = CollectConfig(
        start_urls=(site_server.url("index.html"),), episodes=1, steps_per_episode=4, seed=3
    )
    try:
        run_id, stats = collect(env, store, config)
    finally:
        env.close()
    path = tmp_path / "transitions.jsonl"
    assert store.export_jsonl(path, run_id) == stats.stored > 0
    loaded = load_jsonl(path)
    assert loaded == list(store.records(run_id))
    with sessions() as session:
        rows = session.execute(select(Transition).order_by(Transition.id)).scalars().all()
    for record, row in zip(loaded, rows, strict=True):
        assert (record.action, record.observation_after, record.url_after) == (
            row.action,
            row.observation_after,
            row.url_after,
        )
        assert record.screenshot_after == row.screenshot_after and row.screenshot_after is not None
        assert record.screenshot_after.startswith(b"\x89PNG")
        assert record.content_hash == record.expected_hash()
    assert path.read_text(encoding="utf-8").count('"schema":"websynth.transition.v1"') == stats.stored
