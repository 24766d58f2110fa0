"""W leaves in flight per tree, and the URL cache's savings, measured side by side in one run.

The example site's task runs through the worker's own runner (``run_job`` over the HTTP
environment: the three model services as real HTTP servers in processes of their own, the URL
cache in Redis, the tree in Postgres) at W = 1, 2, 4, 8, the same seed and the same number of
expansions, against services that answer at once and against services that wait
``--latency-ms`` (50) before every backend call, the way a GPU model would. The wait is an
``asyncio.sleep`` in front of the scripted backend, so the items of one batch wait together, as
on a batching server; the policy samples one round, so each role is one call per expanded node.

Printed: wall time per expanded node, the speedup over W = 1 (target: >= 0.8 W up to W = 4 at
50 ms), and the engine's share of wall time (wall time with no model call in flight; target < 2%
at 50 ms). Then the URL cache: the task with ``url_first`` off and on, with the world model's
calls by phase, the pages it generated and its completion tokens, against the cache's hit rate
(target: calls and tokens saved about the hit rate). The load average is printed with the figures.

    .venv/bin/python bench/search_parallel.py [--iterations 40] [--latency-ms 50] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.search_overhead import fresh_database, model_services, run_once
from services.search.runner import RunResult
from services.search.schemas import JobDetail

WIDTHS = (1, 2, 4, 8)


def per_node_ms(r: RunResult) -> float:
    return 1000 * r.wall_s / max(r.expanded_nodes, 1)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--iterations", type=int, default=40, help="expansions per job (equal for every W)")
    parser.add_argument("--latency-ms", type=float, default=50.0)
    parser.add_argument("--repeats", type=int, default=3, help="runs per cell; the median is printed")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache-width", type=int, default=4, help="W of the URL-cache comparison")
    parser.add_argument("--pg-admin", default="postgresql://postgres@127.0.0.1:5432/test")
    parser.add_argument("--pg-base", default="postgresql+psycopg://postgres@127.0.0.1:5432")
    parser.add_argument("--redis-url", default="redis://127.0.0.1:6379/0")
    args = parser.parse_args()

    latencies = (0.0, args.latency_ms)
    runs: dict[tuple[float, int], list[RunResult]] = {(ms, w): [] for ms in latencies for w in WIDTHS}
    cache: dict[bool, list[JobDetail]] = {False: [], True: []}
    load_before = os.getloadavg()
    with ExitStack() as stack:
        db_url = fresh_database(args.pg_admin, args.pg_base, stack)
        services = {ms: model_services(ms / 1000, stack, policy_rounds=1) for ms in latencies}

        def job(ms: float, **knobs: Any) -> tuple[RunResult, JobDetail]:
            return run_once(db_url, args.redis_url, services[ms], args.iterations, args.seed, **knobs)

        job(0.0, parallel=1)  # warm-up: connections, compiled statements
        for _ in range(args.repeats):  # interleaved, so drift on a shared machine hits every cell alike
            for ms in latencies:
                for w in WIDTHS:
                    runs[ms, w].append(job(ms, parallel=w, url_first=False)[0])
            for url_first in (False, True):
                cache[url_first].append(
                    job(args.latency_ms, parallel=args.cache_width, url_first=url_first)[1]
                )
    load_after = os.getloadavg()

    def median(ms: float, w: int, fn: Any) -> float:
        return statistics.median(fn(r) for r in runs[ms, w])

    print(
        f"search in parallel: the example task, {args.iterations} expansions, seed {args.seed}, median of "
        f"{args.repeats} runs (Postgres, Redis cache, model services over HTTP); load average "
        f"{load_before[0]:.1f} before, {load_after[0]:.1f} after (1 min), {os.cpu_count()} CPUs"
    )
    print(f"{'':34}" + "".join(f"{f'W = {w}':>12}" for w in WIDTHS))
    rows = [
        ("expanded nodes", lambda r: r.expanded_nodes, "{:.0f}"),
        ("batches", lambda r: r.batches, "{:.0f}"),
        ("wall ms per expanded node", per_node_ms, "{:.2f}"),
        ("engine share of wall time", lambda r: r.engine_s / r.wall_s, "{:.1%}"),
        ("  of which waiting for the db", lambda r: r.db_wait_s / r.wall_s, "{:.1%}"),
    ]
    for ms in latencies:
        for label, fn, fmt in rows:
            cells = "".join(f"{fmt.format(median(ms, w, fn)):>12}" for w in WIDTHS)
            print(f"{f'{ms:g} ms: ' + label:34}{cells}")
        speedups = (median(ms, 1, per_node_ms) / median(ms, w, per_node_ms) for w in WIDTHS)
        print(f"{f'{ms:g} ms: speedup over W = 1':34}" + "".join(f"{f'{x:.2f}x':>12}" for x in speedups))

    def phase(d: JobDetail, name: str, field: str) -> int:
        cost = d.cost.world_model_by_phase.get(name)
        return getattr(cost, field) if cost else 0

    def cached(fn: Any, url_first: bool) -> float:
        return statistics.median(fn(d) for d in cache[url_first])

    rows = [
        ("world-model calls", lambda d: d.cost.by_role["world_model"].calls),
        ("  one phase (full)", lambda d: phase(d, "full", "calls")),
        ("  up to the URL (url)", lambda d: phase(d, "url", "calls")),
        ("  the page after it (page)", lambda d: phase(d, "page", "calls")),
        ("pages generated", lambda d: phase(d, "full", "calls") + phase(d, "page", "calls")),
        ("completion tokens", lambda d: d.cost.by_role["world_model"].completion_tokens),
        ("cache hits", lambda d: d.progress.cache_hits),
        ("calls the cache saved", lambda d: d.progress.cache_saved),
    ]
    print(f"\nURL cache on the example site (W = {args.cache_width}, {args.latency_ms:g} ms, median):")
    print(f"{'':34}{'one phase':>12}{'url first':>12}{'saved':>12}")
    for label, fn in rows:
        off, on = cached(fn, False), cached(fn, True)
        saved = f"{1 - on / off:.1%}" if off and label in ("pages generated", "completion tokens") else ""
        print(f"{label:34}{off:>12.0f}{on:>12.0f}{saved:>12}")
    hits = cached(lambda d: d.progress.cache_hits, False)
    predictions = hits + cached(lambda d: d.progress.cache_misses, False)
    print(f"{'cache hit rate (one phase)':34}{hits / predictions:>12.1%}")


if __name__ == "__main__":
    main()
