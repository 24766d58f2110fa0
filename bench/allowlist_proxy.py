"""What the allowlist's refusing proxy costs: one episode (reset + 6 link clicks on the example site)
with the proxy and with the browser context made without it, alternated in one run.

Admitted hosts bypass the proxy, so the difference is the proxy's start and stop per context and
Chromium's proxy resolution per request; the episode's own requests never pass through it.

    .venv/bin/python bench/allowlist_proxy.py [--rounds 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # not this folder: browser_env is a package

import browser_env.env as env_module
from browser_env import BrowserEnv, EnvConfig, StaticServer, hosts_of
from browser_env.guard import RefusingProxy
from browser_env.launch import launch_chromium

SITE = Path(__file__).resolve().parents[1] / "example_site" / "html"


class WithoutProxy:
    """Stands in for RefusingProxy: the context is made with no proxy at all (the old behaviour)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        pass

    def start(self) -> WithoutProxy:
        return self

    def stop(self) -> None:
        pass

    def playwright_proxy(self) -> None:
        return None


def episode(env: BrowserEnv, url: str) -> None:
    snapshot = env.reset(url)
    for _ in range(6):
        links = [e for e in snapshot.observation.elements if e.role == "link"]
        if not links:
            break
        snapshot = env.step(f"click [{links[len(links) // 2].id}]").snapshot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    args = parser.parse_args()
    times: dict[str, list[float]] = {"with proxy": [], "without": []}
    with StaticServer(SITE) as site, launch_chromium() as running:
        url = site.url("index.html")
        for _ in range(args.rounds + 1):  # the first round warms up and is dropped
            for mode, proxy in (("with proxy", RefusingProxy), ("without", WithoutProxy)):
                env_module.RefusingProxy = proxy  # type: ignore[misc]
                env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=hosts_of([url])))
                started = time.perf_counter()
                episode(env, url)
                times[mode].append(time.perf_counter() - started)
                env.close()
        env_module.RefusingProxy = RefusingProxy  # type: ignore[misc]
    medians = {mode: statistics.median(values[1:]) for mode, values in times.items()}
    for mode, median in medians.items():
        print(f"{mode:>11}: {median:.3f} s per episode (median of {args.rounds})")
    print(f"ratio with/without: {medians['with proxy'] / medians['without']:.2f}")


if __name__ == "__main__":
    main()
