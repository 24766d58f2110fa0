"""The tree inspector in real headless Chromium: the demo's finished job, a running job, the token.

The finished job is the one ``websynth demo`` runs (a subprocess, as a user runs it), served by the
real search API over the demo's own SQLite database, and also opened as the standalone file the
demo writes. The running job goes through the real runner on Postgres, its policy held at a gate
the test opens one expansion at a time, so the page's progress is checked after each committed
iteration by waiting on the page's own state, never on a clock.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, Page, Request

from common.db import make_engine, session_factory
from common.llm.scripted import ScriptedBackend
from common.observation import diff_observations
from common.settings import Settings
from example_site import load_site, scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.api import create_app
from services.search.environment import local_environment
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel
from tests.helpers.servers import running_server

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "inspector-browser-token"
VIEWPORT = {"width": 1500, "height": 900}
WAIT_MS = 20_000
# `WEBSYNTH_INSPECTOR_SCREENSHOT=docs/inspector.png` keeps the screenshot (checked in by hand once)
SCREENSHOT = os.environ.get("WEBSYNTH_INSPECTOR_SCREENSHOT")


@dataclass
class Demo:
    out: Path
    job_id: str
    url: str  # the search API serving the demo's database

    def api(self, path: str) -> Any:
        response = httpx.get(f"{self.url}{path}", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
        response.raise_for_status()
        return response.json()


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Demo]:
    out = tmp_path_factory.mktemp("demo")
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    done = subprocess.run(
        [sys.executable, "-m", "cli.main", "demo", "--out", str(out)],
        cwd=ROOT,
        env={**env, "COLUMNS": "200"},
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert f"{out / 'inspector.html'}" in done.stdout  # the summary says where the page is
    settings = Settings(_env_file=None, database_url=f"sqlite:///{out / 'websynth-demo.db'}")
    settings.search.auth_token = TOKEN
    engine = make_engine(settings.database_url)
    service = JobService(session_factory(engine), settings, enqueue=lambda *_: None)
    (job,) = service.list_jobs().items
    with running_server(create_app(settings, service=service)) as url:
        yield Demo(out, job.id, url)
    engine.dispose()


def open_with_token(browser: Browser, url: str) -> tuple[Page, list[Request]]:
    """A fresh tab at ``url``; the token typed into the page's form when it asks for it."""
    page = browser.new_page(viewport=VIEWPORT)
    requests: list[Request] = []
    page.on("request", requests.append)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    page.wait_for_selector("#auth:not([hidden])", timeout=WAIT_MS)
    page.fill("#auth input", TOKEN)
    page.click("#auth button")
    page.wait_for_function("document.body.dataset.drawnNodes || document.body.dataset.jobs", timeout=WAIT_MS)
    assert not errors, errors
    return page, requests


def drawn_ids(page: Page, selector: str = "g.node") -> list[int]:
    return sorted(page.eval_on_selector_all(selector, "els => els.map(e => Number(e.dataset.id))"))


def test_the_page_of_the_demo_job_draws_every_node_of_the_tree(browser: Browser, demo: Demo) -> None:
    page, requests = open_with_token(browser, f"{demo.url}/ui/jobs/{demo.job_id}")
    tree = demo.api(f"/v1/jobs/{demo.job_id}/tree")["nodes"]
    assert drawn_ids(page) == [n["id"] for n in tree]
    assert page.locator("path.link").count() == len(tree) - 1
    assert page.text_content("#s-nodes") == str(len(tree))
    for kind in {n["terminal_reason"] for n in tree} - {None}:  # terminal reasons are marked
        marked = drawn_ids(page, f"g.node.t-{kind}")
        assert marked == [n["id"] for n in tree if n["terminal_reason"] == kind], kind
    # coloured by value, sized by visits
    drawn = page.eval_on_selector_all(
        "g.node",
        "els => els.map(e => [Number(e.dataset.id), e.querySelector('circle').getAttribute('fill'),"
        " Number(e.querySelector('circle').getAttribute('r'))])",
    )
    fill = {i: f for i, f, _ in drawn}
    size = {i: r for i, _, r in drawn}
    by_value: dict[float, set[str]] = {}
    for n in tree:
        by_value.setdefault(n["value"], set()).add(fill[n["id"]])
    assert all(len(fills) == 1 for fills in by_value.values())
    assert fill[max(tree, key=lambda n: n["value"])["id"]] != fill[min(tree, key=lambda n: n["value"])["id"]]
    by_visits = sorted(tree, key=lambda n: n["visits"])
    assert size[by_visits[0]["id"]] < size[by_visits[-1]["id"]] == size[0]  # the root is visited most
    # refused without the token, the page asked for it and sent it in a header, never in a URL
    sent = [r.headers.get("authorization") for r in requests if "/v1/" in r.url]
    assert sent == [None, *[f"Bearer {TOKEN}"] * (len(sent) - 1)] and len(sent) > 1
    assert not [r.url for r in requests if TOKEN in r.url]
    page.close()


def best_valuable(trajectories: list[dict[str, Any]]) -> dict[str, Any]:
    """The most valuable valuable trajectory, then the one with the fewest steps, then the first."""
    valuable = [t for t in trajectories if t["kind"] == "valuable"]
    return min(valuable, key=lambda t: (-t["value"], len(t["steps"]), t["ordinal"]))


def highlighted(page: Page) -> tuple[list[int], list[tuple[int, int]]]:
    links = page.eval_on_selector_all(
        "path.link.hl", "els => els.map(e => [e.__data__.source.data.id, e.__data__.target.data.id])"
    )
    return drawn_ids(page, "g.node.hl"), sorted(map(tuple, links))


def test_the_highlights_mark_exactly_the_nodes_of_each_trajectory(browser: Browser, demo: Demo) -> None:
    page, _ = open_with_token(browser, f"{demo.url}/ui/jobs/{demo.job_id}")
    trajectories = demo.api(f"/v1/jobs/{demo.job_id}/trajectories")["items"]
    best = best_valuable(trajectories)
    assert page.input_value("#highlight") == "best"  # shown from the start
    nodes, links = highlighted(page)
    assert nodes == sorted(best["node_path"])
    assert links == sorted(pairwise(best["node_path"]))
    rollback = next(t for t in trajectories if t["kind"] == "rollback")
    page.select_option("#highlight", f"t{rollback['ordinal']}")
    nodes, links = highlighted(page)
    path = rollback["node_path"]  # root..P, S, P, C, ...: the detour S is a child of P too
    assert nodes == sorted(set(path))
    assert links == sorted({tuple(sorted(p)) for p in pairwise(path)})
    options = page.eval_on_selector_all("#highlight option", "els => els.map(e => e.value)")
    assert options == ["none", "best", *[f"t{t['ordinal']}" for t in trajectories]]
    page.select_option("#highlight", "none")
    assert highlighted(page) == ([], [])
    page.close()


def test_clicking_a_node_shows_its_page_reason_and_model_calls(
    browser: Browser, demo: Demo, tmp_path: Path
) -> None:
    page, _ = open_with_token(browser, f"{demo.url}/ui/jobs/{demo.job_id}")
    tree = {n["id"]: n for n in demo.api(f"/v1/jobs/{demo.job_id}/tree")["nodes"]}
    best = best_valuable(demo.api(f"/v1/jobs/{demo.job_id}/trajectories")["items"])
    node = tree[best["node_path"][3]]  # a step of the answer: a page the search navigated to
    page.click(f'g.node[data-id="{node["id"]}"] circle')
    page.wait_for_selector('#panel [data-field="page"]', timeout=WAIT_MS)
    panel = page.locator("#panel")
    assert panel.locator("h2").text_content() == f"node {node['id']}"
    assert panel.locator('[data-field="action"] code').text_content() == node["action"]
    assert node["reason"] and node["reason"] in panel.locator('[data-field="reason"]').text_content()
    assert f"score {node['score']} / 5" in panel.locator('[data-field="reason"]').text_content()
    assert node["reasoning"] in panel.locator('[data-field="reasoning"]').text_content()
    assert panel.locator('[data-field="url"] code').text_content() == node["url"]
    cache = panel.locator('[data-field="page-cache"]').text_content()
    assert ("from the URL cache" in cache) == (node["page_cache"] == "hit") and node["page_cache"]
    lines = page.eval_on_selector_all(".page-lines .line", "els => els.map(e => e.textContent)")
    assert lines == node["observation"].replace("\t", "  ").split("\n")  # the whole page
    diff = diff_observations(tree[node["parent_id"]]["observation"], node["observation"])
    assert page.locator(".page-lines .line.added").count() == len(diff.added) > 0
    assert page.locator(".page-lines .line.changed").count() == len(diff.changed)
    assert f"against node {node['parent_id']}'s page" in panel.locator('[data-field="diff"]').text_content()
    calls = panel.locator("table.calls tbody tr")
    assert calls.count() == 3  # the world model and reward calls that made it, the policy's on it
    roles = sorted(calls.nth(i).locator("td").first.text_content() for i in range(3))
    assert roles == ["policy", "reward", "world model"]
    png = page.screenshot(path=str(tmp_path / "inspector.png"))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (VIEWPORT["width"], VIEWPORT["height"])
    if SCREENSHOT:
        shutil.copyfile(tmp_path / "inspector.png", ROOT / SCREENSHOT)
    page.close()


def test_without_the_token_the_api_refuses_and_the_page_shows_nothing(browser: Browser, demo: Demo) -> None:
    for path in ("inspector", "nodes/0", "inspector.html"):
        assert httpx.get(f"{demo.url}/v1/jobs/{demo.job_id}/{path}").status_code == 401
        wrong = {"Authorization": "Bearer not-it"}
        assert httpx.get(f"{demo.url}/v1/jobs/{demo.job_id}/{path}", headers=wrong).status_code == 401
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(f"{demo.url}/ui/jobs/{demo.job_id}")
    page.wait_for_selector("#auth:not([hidden])", timeout=WAIT_MS)
    assert "needs its bearer token" in page.text_content("#auth .auth-message")
    page.fill("#auth input", "not-it")
    page.click("#auth button")
    page.wait_for_function(
        "document.querySelector('#auth .auth-message').textContent.includes('refused this token')"
        " && !document.querySelector('#auth').hidden",
        timeout=WAIT_MS,
    )
    assert page.locator("g.node").count() == 0
    assert "drawnNodes" not in page.evaluate("({...document.body.dataset})")
    assert demo.job_id not in page.text_content("#objective")
    page.close()


def test_the_standalone_file_shows_the_same_tree_with_no_server(browser: Browser, demo: Demo) -> None:
    page = browser.new_page(viewport=VIEWPORT)
    requests: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    page.goto((demo.out / "inspector.html").as_uri())
    page.wait_for_function("document.body.dataset.drawnNodes", timeout=WAIT_MS)
    tree = demo.api(f"/v1/jobs/{demo.job_id}/tree")["nodes"]
    assert drawn_ids(page) == [n["id"] for n in tree]
    assert page.locator("#auth").is_hidden()
    node = next(n for n in tree if n["depth"] == 2)
    page.click(f'g.node[data-id="{node["id"]}"] circle')
    page.wait_for_selector('#panel [data-field="reason"]', timeout=WAIT_MS)
    assert node["reason"] in page.text_content('#panel [data-field="reason"]')
    assert all(url.startswith(("file:", "data:")) for url in requests), requests  # nothing fetched
    page.close()


# --- a running job ---------------------------------------------------------------------------------


class ScriptedGatedPolicy:
    """The example site's scripted policy, waiting for the test's go before each expansion."""

    def __init__(self, settings: Settings) -> None:
        self.policy = Policy(ScriptedBackend(scripted.policy), settings.policy)
        self.backend = self.policy.backend  # what the runner's health check reads
        self.gate = threading.Semaphore(0)
        self.opened = threading.Event()

    def open(self) -> None:
        """Let every later call through (and any waiting one)."""
        self.opened.set()
        self.gate.release()

    async def propose(self, request: Any) -> Any:
        if not self.opened.is_set():
            await asyncio.to_thread(self.gate.acquire, timeout=60)
        return await self.policy.propose(request)


def test_the_page_of_a_running_job_advances_without_a_reload(browser: Browser, pg_url: str) -> None:
    settings = Settings(_env_file=None, database_url=pg_url)
    settings.search.auth_token = TOKEN
    engine = make_engine(pg_url)
    sessions = session_factory(engine)
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    site = load_site()
    iterations = 4
    job = service.submit(
        JobCreate(
            objective=site.task.intent,
            start_url=site.task.start_url,
            observation=site.page(site.task.start_url).text,
            iterations=iterations,
            parallel=1,  # one expansion per batch: one gate opening commits one iteration
        )
    )
    policy = ScriptedGatedPolicy(settings)
    env = local_environment(
        settings,
        sessions,
        policy=policy,
        world_model=WorldModel(ScriptedBackend(scripted.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(scripted.reward), settings.reward),
    )
    runner = threading.Thread(target=lambda: asyncio.run(run_job(job.id, env)), daemon=True)
    runner.start()
    try:
        with running_server(create_app(settings, service=service)) as url:
            # the job list: the running job, its progress, a link to its page
            page, _ = open_with_token(browser, f"{url}/ui/")
            row = page.locator(f'tr[data-job-id="{job.id}"]')
            page.wait_for_function(
                f"document.querySelector('tr[data-job-id=\"{job.id}\"] .badge').textContent === 'running'",
                timeout=WAIT_MS,
            )
            assert f"0 / {iterations} iterations" in row.locator("td.progress").text_content()
            row.locator("a").click()  # same tab: the token stays in its sessionStorage
            page.wait_for_function("document.body.dataset.drawnNodes === '1'", timeout=WAIT_MS)
            assert page.locator("#auth").is_hidden()
            assert page.locator("#live").is_visible()
            # the policy waits at its gate: the header says so, and the wait grows between polls
            page.wait_for_function(
                "document.getElementById('phase').textContent.startsWith('proposing')", timeout=WAIT_MS
            )
            assert page.locator("#phase").is_visible()
            page.evaluate("window.sameDocument = true")  # gone if the page reloaded
            for done in range(1, iterations + 1):
                policy.gate.release()  # one expansion, then the runner waits again
                page.wait_for_function(f"document.body.dataset.iterations === '{done}'", timeout=WAIT_MS)
                nodes = service.get(job.id).nodes
                page.wait_for_function(f"document.body.dataset.drawnNodes === '{nodes}'", timeout=WAIT_MS)
                assert page.locator("g.node").count() == nodes > done
                assert page.text_content("#s-iterations") == f"{done} / {iterations}"
                assert page.locator("#timeline path.timeline-line").count() == 1
            policy.open()  # extraction asks the policy for closing steps: no more gating
            page.wait_for_function("document.body.dataset.status === 'succeeded'", timeout=WAIT_MS)
            assert page.evaluate("window.sameDocument") is True
            assert page.locator("#live").is_hidden()
            assert page.locator("#phase").is_hidden()  # a finished job is doing nothing
            trajectories = service.trajectories(job.id).items
            options = page.locator("#highlight option").count()
            assert options == 2 + len(trajectories) > 2  # the extracted trajectories appeared
            page.close()
    finally:
        policy.open()
        runner.join(timeout=60)
        engine.dispose()
