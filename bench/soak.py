"""A bounded soak of the search stack with faults on its own instances: nothing accepted is lost.

The whole stack runs as in the fault suite: the search API and the three model services (scripted
backends) as real uvicorn servers in this process, ``--workers`` real Celery worker processes, and
a PostgreSQL, a Redis and a RabbitMQ vhost of the soak's own (``tests/faults/infra.py``), so the
faults never touch the machine's services. Jobs are submitted at a steady rate for two windows of
``--window-s`` seconds each, side by side:

- **calm**: no fault;
- **faults**: a worker SIGKILLed (and a new one started), Redis stopped for ``--outage-s``, a
  burst of 8 jobs and the queue purged (the broker loses the waiting messages), Postgres stopped
  for ``--outage-s``.

Then every accepted job must reach a terminal state (the reconciler re-sends the stranded ones).
Printed per window: jobs accepted and refused (503 while Postgres is down), finished jobs per
minute, submit latency p50/p95, and at the end the outcome of every accepted job (none may be
left queued or running), the re-sends, and the resident memory of the API process and the workers
before and after.

    .venv/bin/python bench/soak.py [--window-s 60] [--workers 2] [--rate 2] [--outage-s 8]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from contextlib import ExitStack, suppress
from dataclasses import dataclass, field
from pathlib import Path

from kombu import Connection

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.db.migrate import upgrade
from tests.faults.infra import FAST_RECONCILER, OwnPostgres, OwnRedis, OwnVhost
from tests.search_service.harness import FINISHED, Stack, build_stack
from tests.search_service.scripted_site import OBJECTIVE, Script, load_site

FIXTURES = Path(__file__).resolve().parents[2] / "shared" / "fixtures"


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@dataclass
class Window:
    name: str
    latencies: list[float] = field(default_factory=list)
    accepted: list[str] = field(default_factory=list)
    refused: int = 0
    started: float = 0.0
    ended: float = 0.0


def submit_for(stack: Stack, site, window: Window, seconds: float, rate: float, seed0: int) -> None:
    window.started = time.monotonic()
    i = 0
    while time.monotonic() - window.started < seconds:
        body = {
            "objective": OBJECTIVE, "start_url": site.root_url, "observation": site.root_page,
            "iterations": 6, "parallel": 2, "seed": seed0 + i,
        }  # fmt: skip
        t0 = time.monotonic()
        try:
            answer = stack.api.post("/v1/jobs", json=body, timeout=30)
            ok = answer.status_code == 201
        except Exception:
            ok = False
        window.latencies.append(time.monotonic() - t0)
        if ok:
            window.accepted.append(answer.json()["id"])
        else:
            window.refused += 1
        i += 1
        time.sleep(max(0.0, 1 / rate - (time.monotonic() - t0)))
    window.ended = time.monotonic()


def finished_by(stack: Stack, ids: list[str], until: float) -> dict[str, dict]:
    jobs: dict[str, dict] = {}
    while True:
        for job_id in ids:
            if job_id not in jobs or jobs[job_id]["status"] not in FINISHED:
                with suppress(Exception):
                    jobs[job_id] = stack.job(job_id)
        if all(j["status"] in FINISHED for j in jobs.values()) and len(jobs) == len(ids):
            return jobs
        if time.monotonic() > until:
            return jobs
        time.sleep(0.5)


def p(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    return statistics.quantiles(values, n=100, method="inclusive")[q - 1] if len(values) > 1 else values[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--window-s", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rate", type=float, default=2.0, help="submits per second")
    parser.add_argument("--outage-s", type=float, default=8.0)
    parser.add_argument("--drain-s", type=float, default=180.0, help="how long accepted jobs may take to end")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    site = load_site(FIXTURES)

    with ExitStack() as stack_exit, tempfile.TemporaryDirectory() as tmp:
        pg = OwnPostgres().init()
        stack_exit.callback(pg.destroy)
        upgrade(pg.url)
        own_redis = OwnRedis(Path(tmp)).start()
        stack_exit.callback(own_redis.stop)
        vhost = OwnVhost().create()
        stack_exit.callback(vhost.delete)
        stack = build_stack(
            Script(site), Path(tmp), stack_exit, db_url=pg.url, redis_url=own_redis.url, broker_url=vhost.url,
            **FAST_RECONCILER,
        )  # fmt: skip
        for _ in range(args.workers):
            stack.start_worker()
        time.sleep(5)  # the workers boot
        memory_before = {
            "api": rss_mib(os.getpid()),
            **{f"worker {w.proc.pid}": rss_mib(w.proc.pid) for w in stack.workers},
        }

        calm = Window("calm")
        submit_for(stack, site, calm, args.window_s, args.rate, 1_000)

        faults = Window("faults")
        events: list[str] = []

        def inject() -> None:
            w, o = args.window_s, args.outage_s
            time.sleep(w * 0.15)
            victim = stack.workers[0]
            victim.kill()
            stack.workers.remove(victim)
            stack.start_worker()
            events.append(f"{time.monotonic() - faults.started:5.1f} s: SIGKILL a worker, start another")
            time.sleep(w * 0.15)
            own_redis.stop()
            events.append(f"{time.monotonic() - faults.started:5.1f} s: Redis down for {o:g} s")
            time.sleep(o)
            own_redis.start()
            time.sleep(w * 0.1)
            for i in range(8):  # a burst, so the queue holds waiting messages to lose
                body = {
                    "objective": OBJECTIVE, "start_url": site.root_url, "observation": site.root_page,
                    "iterations": 6, "parallel": 2, "seed": 3_000 + i,
                }  # fmt: skip
                answer = stack.api.post("/v1/jobs", json=body, timeout=30)
                if answer.status_code == 201:
                    faults.accepted.append(answer.json()["id"])
            with Connection(vhost.url) as conn:
                lost = conn.default_channel.queue_purge(stack.settings.search.queue) or 0
            events.append(f"{time.monotonic() - faults.started:5.1f} s: queue purged ({lost} messages lost)")
            time.sleep(w * 0.1)
            pg.stop()
            events.append(f"{time.monotonic() - faults.started:5.1f} s: Postgres down for {o:g} s")
            time.sleep(o)
            pg.start()

        injector = threading.Thread(target=inject, daemon=True)
        faults.started = time.monotonic()
        injector.start()
        submit_for(stack, site, faults, args.window_s, args.rate, 2_000)
        injector.join()

        ids = calm.accepted + faults.accepted
        jobs = finished_by(stack, ids, time.monotonic() + args.drain_s)
        memory_after = {
            "api": rss_mib(os.getpid()),
            **{f"worker {w.proc.pid}": rss_mib(w.proc.pid) for w in stack.workers},
        }

        print(f"soak: {args.workers} workers, {args.rate:g} submits/s, windows of {args.window_s:g} s, "
              f"6-iteration jobs on scripted models; own Postgres, Redis, RabbitMQ vhost")  # fmt: skip
        for e in events:
            print("  fault at", e)
        print(f"{'':28}{'calm':>12}{'faults':>12}{'ratio':>9}")
        rows = []
        for w in (calm, faults):
            done = [jobs[j] for j in w.accepted if j in jobs and jobs[j]["status"] in FINISHED]
            last = max((j["finished_at"] for j in done), default=None)
            rows.append((w, done, last))

        def per_min(w: Window, done: list[dict]) -> float:
            return len(done) / ((w.ended - w.started) / 60)

        values = {
            "jobs accepted": [len(w.accepted) for w in (calm, faults)],
            "submits refused (503)": [w.refused for w in (calm, faults)],
            "jobs/min submitted+ended": [per_min(w, d) for w, d, _ in rows],
            "submit p50 (ms)": [1000 * p(w.latencies, 50) for w in (calm, faults)],
            "submit p95 (ms)": [1000 * p(w.latencies, 95) for w in (calm, faults)],
        }
        for name, (a, b) in values.items():
            ratio = f"{b / a:9.2f}" if a else "        -"
            print(f"{name:28}{a:12.1f}{b:12.1f}{ratio}")
        outcome: dict[str, int] = {}
        for j in ids:
            status = jobs.get(j, {}).get("status", "unknown")
            outcome[status] = outcome.get(status, 0) + 1
        requeued = sum(1 for j in jobs.values() if j.get("requeues"))
        print("outcome of every accepted job:", outcome, f"(re-sent by the reconciler: {requeued})")
        stranded = [j for j in ids if jobs.get(j, {}).get("status") not in FINISHED]
        print("stranded (not terminal):", len(stranded))
        failed = [jobs[j]["error"] for j in ids if jobs.get(j, {}).get("status") == "failed"]
        for error in failed[:5]:
            print("  failed:", (error or "")[:160])
        print("resident memory (MiB) before -> after (api: this process, the API and the model services;")
        print("a worker SIGKILLed in the fault window has no 'after', its replacement no 'before'):")
        for name in dict.fromkeys([*memory_before, *memory_after]):
            before, after = memory_before.get(name, float("nan")), memory_after.get(name, float("nan"))
            print(f"  {name:14} {before:8.1f} -> {after:8.1f}")


if __name__ == "__main__":
    main()
