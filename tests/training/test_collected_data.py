"""Datasets from transitions the collector gathers from the example site in real Chromium.

The collector writes to a fresh Postgres database (with screenshots); the TextUI builder reads the
rows through ``TransitionStore`` and a scripted teacher that takes images, the world-model builder
reads the collector's JSONL export. Every row's chat is what the serving builders make.
"""

from __future__ import annotations

import asyncio
import json
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from playwright.sync_api import Browser

from browser_env import EnvConfig, StaticServer, hosts_of
from collection import CollectConfig, TransitionStore, collect
from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm import BackendSettings, build_backend
from common.prompts import (
    caption_messages,
    extract_predicted_page,
    extract_predicted_url,
    state_transition_messages,
    world_model_messages,
)
from tests.browser.conftest import SITE_HTML, CheckedEnv, _admin
from tests.browser.conftest import browser as browser  # the module's real Chromium (a fixture)
from tests.training import scripted_teacher
from training.teacher import Teacher
from training.textui import build_textui
from training.transitions import from_records, load_transitions
from training.world_model import build_world_model

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def collected(browser: Browser, tmp_path_factory) -> Iterator[tuple[TransitionStore, Path]]:
    """Two short exploration episodes of the example site, with screenshots, in Postgres + JSONL."""
    name = f"websynth_test_{uuid.uuid4().hex[:12]}"
    _admin(f'CREATE DATABASE "{name}"')
    engine = None
    try:
        url = f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
        upgrade(url)
        engine = make_engine(url)
        store = TransitionStore(session_factory(engine))
        with StaticServer(SITE_HTML) as server:
            env = CheckedEnv(browser, EnvConfig(allowed_hosts=hosts_of([server.base_url]), screenshots=True))
            try:
                config = CollectConfig(
                    start_urls=(server.url("index.html"),), episodes=2, steps_per_episode=4, seed=5
                )
                collect(env, store, config)
            finally:
                env.close()
        export = tmp_path_factory.mktemp("collected") / "transitions.jsonl"
        store.export_jsonl(export)
        yield store, export
    finally:
        if engine is not None:
            engine.dispose()
        _admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_textui_rows_from_the_collectors_database_with_screenshots(collected, tmp_path) -> None:
    store, _ = collected
    transitions = list(from_records(store.records()))
    assert transitions and all(t.screenshot_before and t.screenshot_after for t in transitions)
    teacher = Teacher(
        build_backend(
            BackendSettings(
                backend="scripted", model="vision", script="tests.training.scripted_teacher:textui_teacher"
            )
        ),
        images=True,
    )
    scripted_teacher.calls.clear()
    # Playwright's sync API keeps an event loop running in this thread: build in another one
    with ThreadPoolExecutor(1) as pool:
        report = pool.submit(asyncio.run, build_textui(transitions, teacher, tmp_path)).result()
    assert report.counts["dense_caption"] >= 2 and report.counts["state_transition"] == len(transitions)
    assert report.with_image == report.total and all(c["images"] >= 1 for c in scripted_teacher.calls)
    by_key = {t.key: t for t in transitions}
    for row in rows(tmp_path / "state_transition.jsonl"):
        t = by_key[row["source"]["transition"]]
        assert row["messages"][:2] == state_transition_messages(
            t.observation_before, t.action, url_before=t.url_before, phrasing=row["phrasing"]
        )
        assert row["image"] is True
    for row in rows(tmp_path / "dense_caption.jsonl"):
        t = by_key[row["source"]["transition"]]
        page, url = (
            (t.observation_before, t.url_before)
            if row["source"]["page"] == "before"
            else (t.observation_after, t.url_after)
        )
        assert row["messages"][:2] == caption_messages(page, url, row["phrasing"])
    assert report.sources == sorted({t.source for t in transitions})


def test_world_model_rows_from_the_collectors_jsonl_read_back_as_the_real_pages(collected, tmp_path) -> None:
    _, export = collected
    transitions = load_transitions([export])
    report = build_world_model(transitions, tmp_path)
    written = rows(tmp_path / "world_model.jsonl")
    assert len(written) == report.total >= 3
    by_key = {t.key: t for t in transitions}
    for row in written:
        t = by_key[row["source"]["transition"]]
        assert row["messages"][:2] == world_model_messages(t.observation_before, t.url_before, t.action)
        reply = row["messages"][2]["content"]
        assert extract_predicted_page(reply) == t.observation_after
        assert extract_predicted_url(reply, base_url=t.url_before) == t.url_after
    assert report.total + sum(report.dropped.values()) + report.duplicates == len(transitions)
