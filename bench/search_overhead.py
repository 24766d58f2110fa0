"""How much of a search job's wall time is the engine itself, with fast and with slow models.

The same job (the example site's task, same seed, same budget) runs twice through the worker's
own runner (``run_job`` with the HTTP environment: model services over HTTP, the URL cache in
Redis, the tree in Postgres), once against model services that answer at once and once against
services that wait ``--latency-ms`` (50 by default) before each backend call, the way a GPU model
would. Printed side by side: the engine's own time per expanded node (wall time minus the time
spent waiting for model calls; selection, backpropagation, request building, cache lookups and the
per-iteration database commit are all in it) and that time as a fraction of the wall time.

The model services run on the scripted backend (the example site's replies), each a real uvicorn
server in a process of its own (as a model server is: its work does not share this process's
interpreter lock with the engine); the delay is an ``asyncio.sleep`` in front of the backend, so
concurrent items of one batch wait together, as on a batching GPU server.

    .venv/bin/python bench/search_overhead.py [--iterations 30] [--latency-ms 50] [--repeats 3] [--parallel 1]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import subprocess
import sys
import time
import uuid
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx
import psycopg
import redis

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from example_site import load_site
from example_site import scripted as replies
from services.app import ROLE_CLASSES, create_app
from services.search.environment import job_environment, process_sessions
from services.search.jobs import JobService
from services.search.runner import RunResult, run_job
from services.search.schemas import JobCreate, JobDetail
from services.verbs import ROLES

ROOT = Path(__file__).resolve().parents[1]


class DelayedBackend:
    """The scripted backend behind a fixed wait: a stand-in for a model's generation time."""

    def __init__(self, inner: ScriptedBackend, delay_s: float) -> None:
        self.inner = inner
        self.delay_s = delay_s
        self.name = inner.name
        self.model = inner.model

    async def generate(self, messages: list[dict[str, str]], **kwargs: Any) -> Any:
        if self.delay_s:
            await asyncio.sleep(self.delay_s)
        return await self.inner.generate(messages, **kwargs)

    async def aclose(self) -> None:
        await self.inner.aclose()


def delayed_service() -> Any:
    """The uvicorn factory of one benchmark service: ``BENCH_ROLE`` on the example site's script
    behind ``BENCH_DELAY_S`` per backend call; ``BENCH_POLICY_ROUNDS`` caps the policy's rounds."""
    role, delay_s = os.environ["BENCH_ROLE"], float(os.environ["BENCH_DELAY_S"])
    section = getattr(Settings(_env_file=None), role)
    section.llm.max_tokens = 100_000
    if role == "policy" and os.environ.get("BENCH_POLICY_ROUNDS"):
        section.max_rounds = int(os.environ["BENCH_POLICY_ROUNDS"])
    obj = ROLE_CLASSES[role](DelayedBackend(ScriptedBackend(getattr(replies, role)), delay_s), section)
    return create_app(role, obj, section)


def model_services(delay_s: float, stack: ExitStack, policy_rounds: int | None = None) -> dict[str, str]:
    """The three services as processes (stopped with ``stack``); their URLs by role."""
    urls = {}
    for role in ROLES:
        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        sock.listen(128)
        env = {**os.environ, "PYTHONPATH": str(ROOT), "BENCH_ROLE": role, "BENCH_DELAY_S": str(delay_s)}
        env = {k: v for k, v in env.items() if not k.startswith("WEBSYNTH_")}
        if policy_rounds is not None:
            env["BENCH_POLICY_ROUNDS"] = str(policy_rounds)
        command = [sys.executable, "-m", "uvicorn", "--factory", "bench.search_overhead:delayed_service",
                   "--fd", str(sock.fileno()), "--log-level", "warning"]  # fmt: skip
        proc = subprocess.Popen(command, cwd=ROOT, env=env, pass_fds=(sock.fileno(),))
        stack.callback(_stop, proc, sock)
        urls[role] = f"http://127.0.0.1:{sock.getsockname()[1]}"
    for url in urls.values():
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit(f"the benchmark service at {url} did not start")
            time.sleep(0.1)
    return urls


def _stop(proc: subprocess.Popen[bytes], sock: socket.socket) -> None:
    proc.terminate()
    proc.wait(timeout=10)
    sock.close()


def fresh_database(admin_url: str, base_url: str, stack: ExitStack) -> str:
    name = f"websynth_bench_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(admin_url, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')

    def drop() -> None:
        with psycopg.connect(admin_url, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    stack.callback(drop)
    url = f"{base_url}/{name}"
    upgrade(url)
    return url


def run_once(
    db_url: str, redis_url: str, urls: dict[str, str], iterations: int, seed: int, **knobs: Any
) -> tuple[RunResult, JobDetail]:
    """One job of the example task against the services at ``urls``; ``knobs`` are job-spec knobs."""
    namespace = f"websynth_bench_{uuid.uuid4().hex[:10]}"
    settings = Settings(
        database_url=db_url, redis_url=redis_url,
        policy={"url": urls["policy"]}, world_model={"url": urls["world_model"]},
        reward={"url": urls["reward"]}, search={"cache_namespace": namespace},
    )  # fmt: skip
    sessions = process_sessions(db_url)
    config = load_site().task_config()
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    job = service.submit(
        JobCreate(
            objective=config["intent"],
            start_url=config["start_url"],
            observation=config["state"],
            iterations=iterations,
            seed=seed,
            **knobs,
        )
    )
    env = job_environment(settings, sessions)
    env.extract = False  # the search loop only: extraction runs once per job, after it
    result = asyncio.run(run_job(job.id, env, worker_id="bench"))
    client = redis.Redis.from_url(redis_url)
    keys = list(client.scan_iter(match=f"{namespace}:*"))
    if keys:
        client.unlink(*keys)
    client.close()
    if result.status != "succeeded":
        raise SystemExit(f"the benchmark job did not succeed: {result}")
    return result, service.get(job.id)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--latency-ms", type=float, default=50.0)
    parser.add_argument("--repeats", type=int, default=3, help="runs per latency; the median is printed")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parallel", type=int, default=1, help="W (bench/search_parallel.py compares them)")
    parser.add_argument("--pg-admin", default="postgresql://postgres@127.0.0.1:5432/test")
    parser.add_argument("--pg-base", default="postgresql+psycopg://postgres@127.0.0.1:5432")
    parser.add_argument("--redis-url", default="redis://127.0.0.1:6379/0")
    args = parser.parse_args()

    latencies = [0.0, args.latency_ms]
    results: dict[float, list[RunResult]] = {ms: [] for ms in latencies}
    with ExitStack() as stack:
        db_url = fresh_database(args.pg_admin, args.pg_base, stack)
        services = {ms: model_services(ms / 1000, stack) for ms in latencies}
        run_once(db_url, args.redis_url, services[0.0], 3, args.seed)  # warm-up: connections, statements
        for _ in range(args.repeats):
            for ms in latencies:  # interleaved, so drift on a shared machine hits both alike
                knobs = {"parallel": args.parallel}
                result, _ = run_once(
                    db_url, args.redis_url, services[ms], args.iterations, args.seed, **knobs
                )
                results[ms].append(result)

    def median(ms: float, fn: Any) -> float:
        return statistics.median(fn(r) for r in results[ms])

    rows = [
        ("expanded nodes per run", lambda r: r.expanded_nodes, "{:.0f}"),
        ("new nodes per run", lambda r: r.new_nodes, "{:.0f}"),
        ("wall time (s)", lambda r: r.wall_s, "{:.3f}"),
        ("waiting for models (s)", lambda r: r.model_wait_s, "{:.3f}"),
        ("database commits (s)", lambda r: r.db_write_s, "{:.3f}"),
        ("  of them waited for (s)", lambda r: r.db_wait_s, "{:.3f}"),
        ("engine ms per expanded node", lambda r: 1000 * r.engine_s / max(r.expanded_nodes, 1), "{:.2f}"),
        ("  of which db wait ms", lambda r: 1000 * r.db_wait_s / max(r.expanded_nodes, 1), "{:.2f}"),
        ("engine share of wall time", lambda r: r.engine_s / r.wall_s, "{:.1%}"),
    ]
    header = [f"{ms:g} ms model latency" for ms in latencies]
    print(
        f"search overhead: {args.iterations} iterations, W = {args.parallel}, seed {args.seed}, "
        f"median of {args.repeats} runs (Postgres, Redis cache, model services over HTTP)"
    )
    print(f"{'':32}" + "".join(f"{h:>24}" for h in header))
    for label, fn, fmt in rows:
        print(f"{label:32}" + "".join(f"{fmt.format(median(ms, fn)):>24}" for ms in latencies))


if __name__ == "__main__":
    main()
