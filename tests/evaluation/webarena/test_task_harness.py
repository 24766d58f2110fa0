"""A WebArena task end to end in real Chromium, against a local site standing in for a deployment.

The example site's HTML plays the shopping site: the config names ``__SHOPPING__``, which the
settings map to the loopback server, starts logged in from a storage-state file in
``auth_dir`` (the cookie WebArena's auto_login would have saved), and is judged by all three
evaluators on the final page: the answer (string_match), the URL (url_match) and the session
cookie read by JavaScript on the page (program_html). A scripted correct policy passes; a
wrong answer, a wrong page, or no login fails.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser

from browser_env import BrowserEnv, StaticServer
from common.settings import Settings, WebArenaSettings
from evaluation.task import Episode, EpisodeStep
from evaluation.webarena.config import ConfigError
from evaluation.webarena.task import WebArenaSuite, webarena_suite
from example_site import HTML_DIR

REVIEWS = "aurora-anc-wireless-over-ear-headphones-reviews.html"
CONFIG = {
    "task_id": 9001,
    "sites": ["shopping"],
    "require_login": True,
    "storage_state": "./.auth/shopping_state.json",
    "start_url": "__SHOPPING__/index.html",
    "intent": "List out reviewers who mention ear cushions getting warm for the Aurora ANC headphones",
    "eval": {
        "eval_types": ["string_match", "url_match", "program_html"],
        "reference_answers": {"must_include": ["Dana Whitfield", "Marcus Lee"]},
        "reference_url": f"__SHOPPING__/{REVIEWS}",
        "program_html": [
            {
                "url": "last",
                "locator": "document.cookie",
                "required_contents": {"must_include": ["customer=emma"]},
            }
        ],
    },
}


@pytest.fixture(scope="module")
def site() -> Iterator[StaticServer]:
    with StaticServer(HTML_DIR) as server:
        yield server


@pytest.fixture
def settings(site: StaticServer, tmp_path: Path) -> WebArenaSettings:
    (tmp_path / "auth").mkdir()
    state = {
        "cookies": [
            {
                "name": "customer",
                "value": "emma",
                "domain": "127.0.0.1",
                "path": "/",
                "expires": -1,
                "httpOnly": False,
                "secure": False,
                "sameSite": "Lax",
            }
        ],
        "origins": [],
    }
    (tmp_path / "auth" / "shopping_state.json").write_text(json.dumps(state))
    tasks = tmp_path / "tasks.json"
    other_site = {**CONFIG, "task_id": 9002, "sites": ["gitlab"], "start_url": "__GITLAB__"}
    tasks.write_text(json.dumps([CONFIG, other_site]))
    return WebArenaSettings(
        shopping=site.base_url, auth_dir=str(tmp_path / "auth"), test_file=str(tasks), settle_s=0
    )


def play(
    env: BrowserEnv, suite: WebArenaSuite, actions: list[tuple[str, str]], answer: str | None
) -> Episode:
    """Run (role, name) clicks/types by what the page shows, then stop; the verdict of the end page."""
    task = suite.task("9001")
    start = task.start(env, seed=0)
    episode = Episode(suite.name, task.task_id, 0, 0, start.objective, start.snapshot.url)
    snap = start.snapshot
    for i, (verb, name) in enumerate(actions):
        element = next(e for e in snap.observation.elements if e.name == name and e.interactive)
        action = (
            f"type [{element.id}] [Aurora ANC headphones] [1]" if verb == "type" else f"click [{element.id}]"
        )
        result = env.step(action)
        assert result.ok, result.error
        episode.steps.append(EpisodeStep(i, snap.url, snap.text, action))
        snap = result.snapshot
    episode.answer = answer
    episode.verdict = task.evaluate(env, episode)
    return episode


PATH = [
    ("type", "Search"),
    ("click", "Aurora ANC Wireless Over-Ear Headphones, 40-Hour Battery, Bluetooth 5.3 (Midnight Black)"),
    ("click", "Reviews (4)"),
]


def test_a_correct_policy_passes_all_three_evaluators(browser: Browser, settings: WebArenaSettings) -> None:
    suite = webarena_suite(Settings(webarena=settings))
    assert [p.task_id for p in suite.problems("test")] == ["9001"]  # the gitlab task needs gitlab set
    env = BrowserEnv(browser, suite.env_config())
    try:
        episode = play(env, suite, PATH, "Dana Whitfield and Marcus Lee")
        assert episode.verdict.success and episode.verdict.score == 1.0
        assert episode.verdict.details["url_match"]["score"] == 1.0
        assert episode.verdict.details["program_html"]["checks"][0]["selected"] == "customer=emma"
        wrong_answer = play(env, suite, PATH, "Dana Whitfield")
        assert not wrong_answer.verdict.success and wrong_answer.verdict.reason == "failed: string_match"
        wrong_page = play(env, suite, PATH[:2], "Dana Whitfield and Marcus Lee")
        assert wrong_page.verdict.reason == "failed: url_match"
        never_stopped = play(env, suite, PATH, None)
        assert never_stopped.verdict.score == 0.0
    finally:
        env.close()
        suite.close()


def test_a_task_that_starts_logged_in_needs_the_auth_folder(
    browser: Browser, settings: WebArenaSettings
) -> None:
    suite = webarena_suite(Settings(webarena=settings.model_copy(update={"auth_dir": None})))
    env = BrowserEnv(browser, suite.env_config())
    try:
        with pytest.raises(ConfigError, match="WEBSYNTH_WEBARENA__AUTH_DIR"):
            suite.task("9001").start(env, seed=0)
    finally:
        env.close()


def test_suites_name_what_to_set() -> None:
    with pytest.raises(ConfigError, match="WEBSYNTH_WEBARENA__TEST_FILE"):
        webarena_suite(Settings(webarena=WebArenaSettings()))
    with pytest.raises(KeyError, match="no task"):
        WebArenaSuite("webarena", [], WebArenaSettings()).task("1")


def test_a_fuzzy_task_without_a_judge_model_names_the_setting() -> None:
    from evaluation.webarena.config import TaskConfig

    raw = {
        "task_id": 7,
        "intent": "Who?",
        "eval": {"eval_types": ["string_match"], "reference_answers": {"fuzzy_match": ["Emma"]}},
    }
    config = TaskConfig(7, "Who?", ("shopping",), ("http://x",), ("string_match",), None, raw)
    suite = WebArenaSuite("webarena", [config], WebArenaSettings())  # the judge: scripted, no script

    class FakeNoPage:
        page = None

    episode = Episode("webarena", "7", 0, 0, "Who?", "http://x", answer="Emma")
    with pytest.raises(ConfigError, match="WEBSYNTH_WEBARENA__JUDGE__BACKEND"):
        suite.task("7").evaluate(FakeNoPage(), episode)  # type: ignore[arg-type]


def test_webarenas_own_site_variables_fill_unset_sites(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GITLAB", "http://gitlab.example:8023")
    monkeypatch.setenv("SHOPPING", "http://shop.example:7770")
    settings = WebArenaSettings(shopping="http://mine:7770")
    assert settings.gitlab == "http://gitlab.example:8023"  # as `websynth capture` reads it
    assert settings.shopping == "http://mine:7770"  # WEBSYNTH_WEBARENA__SHOPPING wins
