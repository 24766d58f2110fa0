"""Time per ``observe()`` and per ``step()`` of the browser environment, median of many runs.

Two sites: the example site served on loopback (a Magento-like shop page) and the MiniWoB++ tasks
``click-button`` and ``enter-text``. ``step()`` includes the observation of the page it leads to,
as WebArena's ``env.step`` does, so each step row also shows its ratio to ``observe()`` alone. The
last example-site row is our observation plus WebArena's per-node bounds pass (its processor
measures every node's box over CDP when it observes, two calls per node; we measure a box only
when an action needs one).

    .venv/bin/python bench/browser_env.py [--reps 60]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

if __name__ == "__main__" and not __package__:
    # Run as a file, this script's folder comes first on sys.path and its own name would shadow
    # the browser_env package it measures.
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from browser_env import BrowserEnv, EnvConfig, StaticServer, StepResult
from browser_env.launch import launch_chromium
from browser_env.miniwob import MiniWoBTask, serve_miniwob
from common.observation import Observation

SITE = Path(__file__).resolve().parents[1] / "example_site" / "html"
_RECT_JS = """function() {
  if (this.nodeType == 3) { var r = document.createRange(); r.selectNode(this);
    var rect = r.getBoundingClientRect().toJSON(); r.detach(); return rect; }
  return this.getBoundingClientRect().toJSON(); }"""


def timed(fn: Callable[[], object], reps: int) -> list[float]:
    """Seconds per call of ``fn``."""
    out = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def timed_steps(
    env: BrowserEnv,
    reps: int,
    action: Callable[[Observation], str],
    before: Callable[[], object] | None = None,
    step: Callable[[str], StepResult] | None = None,
) -> list[float]:
    """Seconds per ``step()``; the action is chosen on the current page (ids change per load)."""
    run = step or env.step
    out = []
    for _ in range(reps):
        if before is not None:
            before()
        snapshot = env.last_snapshot or env.observe()
        text = action(snapshot.observation)
        start = time.perf_counter()
        result = run(text)
        out.append(time.perf_counter() - start)
        if not result.ok:
            raise RuntimeError(f"{text} failed on {snapshot.url}: {result.error}")
    return out


def named(role: str, text: str | None = None) -> Callable[[Observation], str]:
    def find(obs: Observation) -> str:
        return next(e.id for e in obs.elements if e.role == role and (text is None or e.text == text))

    return find


def webarena_style_observe(env: BrowserEnv) -> None:
    """Our observation plus WebArena's per-node bounds pass (DOM.resolveNode + getBoundingClientRect)."""
    cdp = env._session(env.page)
    for node in cdp.send("Accessibility.getFullAXTree", {})["nodes"]:
        if "backendDOMNodeId" in node and node.get("role", {}).get("value") != "RootWebArea":
            try:
                obj = cdp.send("DOM.resolveNode", {"backendNodeId": node["backendDOMNodeId"]})["object"]
                cdp.send(
                    "Runtime.callFunctionOn",
                    {"objectId": obj["objectId"], "functionDeclaration": _RECT_JS, "returnByValue": True},
                )
            except Exception:  # WebArena gives such a node union_bound = None
                pass
    env.observe()


def example_site_rows(env: BrowserEnv, server: StaticServer, reps: int) -> list[tuple[str, list[float]]]:
    home = server.url("index.html")
    env.reset(home)
    electronics = named("menuitem", "Electronics")
    search_box = named("combobox")

    def back_home() -> None:
        if env.page.url != home:
            env.step("go_back")

    return [
        ("example-site observe()", timed(env.observe, reps)),
        (
            "example-site step(click link -> new page)",
            timed_steps(env, reps, lambda o: f"click [{electronics(o)}]", before=back_home),
        ),
        (
            "example-site step(go_back)",
            timed_steps(
                env,
                reps,
                lambda o: "go_back",
                before=lambda: env.step(f"click [{electronics(env.observe().observation)}]"),
            ),
        ),
        (
            "example-site step(type [0], same page)",
            timed_steps(env, reps, lambda o: f"type [{search_box(o)}] [ab] [0]"),
        ),
        ("example-site step(scroll [down])", timed_steps(env, reps, lambda o: "scroll [down]")),
        ("example-site observe() + WebArena bounds pass", timed(lambda: webarena_style_observe(env), reps)),
    ]


def miniwob_rows(env: BrowserEnv, server: StaticServer, reps: int) -> list[tuple[str, list[float]]]:
    button = MiniWoBTask(env, server, "click-button")
    button.reset(0)
    rows = [("miniwob click-button observe()", timed(button.observe, reps))]
    seeds = iter(range(1, 10 * reps))

    def wanted_button(obs: Observation) -> str:
        return f"click [{named('button', button.utterance.split(chr(34))[1])(obs)}]"

    def click(action: str) -> StepResult:
        step = button.step(action)
        if step.reward.raw_reward != 1.0:
            raise RuntimeError(f"{action} did not solve click-button: {step.reward}")
        return step.result

    rows.append(
        (
            "miniwob click-button step(click, reward 1)",
            timed_steps(env, reps, wanted_button, before=lambda: button.reset(next(seeds)), step=click),
        )
    )
    text = MiniWoBTask(env, server, "enter-text")
    text.reset(0)
    rows.append(
        (
            "miniwob enter-text step(type [0])",
            timed_steps(env, reps, lambda o: f"type [{named('textbox')(o)}] [x] [0]"),
        )
    )
    rows.append(("miniwob enter-text reset(seed)", timed(lambda: text.reset(3), reps)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=60, help="repetitions per row")
    args = parser.parse_args()
    with launch_chromium() as running, StaticServer(SITE) as site:
        version = running.browser.version
        miniwob = serve_miniwob()
        env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
        try:
            rows = example_site_rows(env, site, args.reps) + miniwob_rows(env, miniwob, args.reps)
        finally:
            env.close()
            miniwob.stop()
    # Each row is compared with the observe() row of its own site (the first row of the site).
    site_of = {name: name.split(" ")[0] for name, _ in rows}
    observe = {}
    for name, times in rows:
        observe.setdefault(site_of[name], statistics.median(times))
    print(f"Chromium {version}, {args.reps} repetitions per row")
    print(f"{'what':52} {'median ms':>10} {'p90 ms':>8} {'x observe()':>12}")
    for name, times in rows:
        median = statistics.median(times)
        p90 = statistics.quantiles(times, n=10)[-1]
        print(f"{name:52} {median * 1000:10.1f} {p90 * 1000:8.1f} {median / observe[site_of[name]]:12.2f}")


if __name__ == "__main__":
    main()
