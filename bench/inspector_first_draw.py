"""Time to first draw of the tree inspector in Chromium: a 2,000-node tree beside a demo-sized one.

Each tree is a seeded synthetic search stored through the real job store (claim, one
``save_batch`` per expansion with k=3 children, values backpropagated by WebMCTS's own
``backpropagate``, pages drawn from the example site, a policy call per expansion and a
world-model and a reward call per child), served by the real search API (uvicorn, SQLite) and
opened in headless Chromium with the token already in the tab's sessionStorage. Time to first
draw = navigation start to the frame after the tree is drawn (the page's
``window.inspector.firstDrawMs``); it includes fetching and parsing the view.
Then, on the drawn page: a click on a node until its panel shows (its page, diff and calls come
from the API), switching the highlighted trajectory, and one zoom step until the next frame.
The two trees' pages take turns, after one discarded warm-up load each. The standalone file of
the big tree (every page inlined) is opened from disk as well.

    .venv/bin/python bench/inspector_first_draw.py [--nodes 2000] [--reps 3]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # the project, not bench/, first

from playwright.sync_api import Browser

from browser_env.launch import launch_chromium
from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.schemas import Usage
from common.settings import Settings
from example_site import load_site
from services.local_server import LocalServer
from services.search.api import create_app
from services.search.inspector import InspectorQueries, standalone_html
from services.search.jobs import BatchWrite, CallRecord, ClaimedJob, JobLifecycle, JobService
from services.search.mcts import BatchReport, Tree, backpropagate
from services.search.schemas import JobCreate

TOKEN = "bench-token"
K = 3


def synthetic_job(service: JobService, store: JobLifecycle, nodes: int, seed: int) -> str:
    """A job whose stored tree has ``nodes`` nodes (rounded up to whole expansions)."""
    rng = random.Random(seed)
    site = load_site()
    pages = list(site.pages.values())
    start = site.page(site.task.start_url)
    job = service.submit(
        JobCreate(objective=site.task.intent, start_url=start.url, observation=start.text, iterations=10**5)
    )
    claim = store.claim(job.id, "bench", max_attempts=3)
    assert isinstance(claim, ClaimedJob), claim
    tree = Tree.new(site.task.intent, start.text, start.url)
    iteration = 0
    while len(tree) < nodes:
        # expand a random open node, deeper ones more often (as UCB's exploitation does)
        open_ = [n for n in tree if not n.expanded and not n.terminal]
        parent = max(rng.sample(open_, min(4, len(open_))), key=lambda n: n.depth)
        parent.expanded = True
        new = []
        for j in range(K):
            page = rng.choice(pages)
            score = rng.randint(1, 5)
            value = (score - 1) / 4
            terminal = rng.random() < 0.12
            new.append(
                tree.add_child(
                    parent.id,
                    action=f"click [{1000 + 7 * j + parent.id}]",
                    reasoning=f"Step {j} from node {parent.id}: the page may lead to the reviews.",
                    observation=page.text,
                    url=page.url,
                    score=score,
                    reason=f"The action reached '{page.title}'.",
                    reward_value=value,
                    value=value,
                    visits=1,
                    terminal=terminal,
                    terminal_reason=rng.choice(["stop", "goal", "failed"]) if terminal else None,
                    page_cache=rng.choice(["hit", "miss"]),
                )
            )
        updated = backpropagate(tree, parent.id)
        usage = Usage(prompt_tokens=900, completion_tokens=120, latency_s=0.4, calls=1)
        calls = [
            CallRecord("policy", prompt_tokens=1200, completion_tokens=200, latency_s=1.1, node=parent.id)
        ]
        for child in new:
            calls.append(
                CallRecord(
                    "world_model",
                    prompt_tokens=900,
                    completion_tokens=500,
                    node=parent.id,
                    action=child.action,
                )
            )
            calls.append(
                CallRecord(
                    "reward", prompt_tokens=800, completion_tokens=20, node=parent.id, action=child.action
                )
            )
        report = BatchReport(
            iteration=iteration, selected=[parent.id], new_nodes=new, updated_nodes=updated, usage=usage
        )
        store.save_batch(
            job.id,
            claim.lease,
            BatchWrite(report, len(tree), tree.best_value(), float(iteration), calls),
        )
        iteration += 1
    return job.id


CLICK_JS = """async (id) => {
  const t0 = performance.now();
  document.querySelector(`g.node[data-id="${id}"]`).dispatchEvent(new MouseEvent("click", {bubbles: true}));
  while (document.querySelector("#panel h2")?.textContent !== `node ${id}`)
    await new Promise((r) => setTimeout(r, 1));
  await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
  return performance.now() - t0;
}"""
HIGHLIGHT_JS = """async (key) => {
  const t0 = performance.now();
  const select = document.getElementById("highlight");
  select.value = key;
  select.dispatchEvent(new Event("change"));
  await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
  return performance.now() - t0;
}"""
ZOOM_JS = """async () => {
  const t0 = performance.now();
  d3.select("#tree").call(state.zoom.scaleBy, 1.5);
  await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
  return performance.now() - t0;
}"""


METRICS = ("first draw", "view JSON", "click", "highlight", "zoom")


def load_once(browser: Browser, url: str, nodes: int) -> dict[str, float]:
    """One fresh tab (token already in its sessionStorage): the page's own timings."""
    context = browser.new_context(viewport={"width": 1500, "height": 900})
    context.add_init_script(f"sessionStorage.setItem('websynth.search.token', '{TOKEN}')")
    page = context.new_page()
    page.goto(url)
    page.wait_for_function("window.inspector && window.inspector.firstDrawMs", timeout=120_000)
    assert page.locator("g.node").count() == nodes
    row = {
        "first draw": page.evaluate("window.inspector.firstDrawMs"),
        "view JSON": page.evaluate(
            "performance.getEntriesByType('resource').filter(e => e.name.endsWith('/inspector'))"
            ".map(e => e.responseEnd - e.startTime)[0] || 0"
        ),
        "click": page.evaluate(CLICK_JS, nodes // 2),
        "highlight": page.evaluate(HIGHLIGHT_JS, "none"),
        "zoom": page.evaluate(ZOOM_JS),
    }
    context.close()
    return row


def measure(browser: Browser, pages: dict[str, tuple[str, int]], reps: int) -> dict[str, dict[str, float]]:
    """Medians per page; the pages take turns (after one discarded warm-up each), so a load
    spike on the shared machine falls on both sides alike."""
    for url, nodes in pages.values():
        load_once(browser, url, nodes)
    runs: dict[str, list[dict[str, float]]] = {key: [] for key in pages}
    for _ in range(reps):
        for key, (url, nodes) in pages.items():
            runs[key].append(load_once(browser, url, nodes))
    return {key: {m: statistics.median(r[m] for r in rows) for m in METRICS} for key, rows in runs.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--nodes", type=int, default=2000)
    parser.add_argument("--small", type=int, default=96, help="the demo-sized tree beside it")
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(_env_file=None, database_url=f"sqlite:///{tmp}/bench.db")
        settings.search.auth_token = TOKEN
        upgrade(settings.database_url)
        sessions = session_factory(make_engine(settings.database_url))
        service = JobService(sessions, settings, enqueue=lambda *_: None)
        store = JobLifecycle(sessions)
        started = time.perf_counter()
        big = synthetic_job(service, store, args.nodes, seed=1)
        small = synthetic_job(service, store, args.small, seed=2)
        sizes = {big: service.get(big).nodes, small: service.get(small).nodes}
        print(
            f"stored two synthetic trees ({sizes[big]} and {sizes[small]} nodes) in "
            f"{time.perf_counter() - started:.1f} s"
        )
        started = time.perf_counter()
        page = standalone_html(InspectorQueries(service), big)
        build_s = time.perf_counter() - started
        standalone = Path(tmp) / "big.html"
        standalone.write_text(page, encoding="utf-8")
        with LocalServer(create_app(settings, service=service)) as server, launch_chromium() as running:
            pages = {job: (f"{server.url}/ui/jobs/{job}", sizes[job]) for job in (small, big)}
            rows = measure(running.browser, pages, args.reps)
            context = running.browser.new_context(viewport={"width": 1500, "height": 900})
            tab = context.new_page()
            tab.goto(standalone.as_uri())
            tab.wait_for_function("window.inspector && window.inspector.firstDrawMs", timeout=120_000)
            file_draw = tab.evaluate("window.inspector.firstDrawMs")
            context.close()
        print(f"\nmedian of {args.reps} page loads, headless Chromium, served by the search API (SQLite)")
        print(f"{'ms':<34}{sizes[small]:>10} nodes{sizes[big]:>10} nodes{'ratio':>10}")
        for name in rows[big]:
            a, b = rows[small][name], rows[big][name]
            label = {
                "first draw": "time to first draw",
                "view JSON": "  of which GET /inspector",
                "click": "click a node -> its panel",
                "highlight": "switch the highlight",
                "zoom": "one zoom step -> next frame",
            }[name]
            print(f"{label:<34}{a:>16.0f}{b:>16.0f}{b / a if a else float('nan'):>10.1f}")
        print(
            f"\nstandalone file of the {sizes[big]}-node tree: {len(page.encode()) / 1e6:.1f} MB, "
            f"built in {build_s:.1f} s, first draw from disk {file_draw:.0f} ms"
        )


if __name__ == "__main__":
    main()
