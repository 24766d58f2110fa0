"""The whole search stack for end-to-end tests, every part real and isolated per test.

- Postgres: a fresh database, migrated with Alembic (``conftest.create_database``).
- Redis: the page cache under a unique key namespace, deleted afterwards.
- RabbitMQ: a unique queue, deleted afterwards.
- The three model services and the search API: real uvicorn servers on free ports (threads of the
  test process, so a test can hold a scripted model call at an exact moment).
- The worker: a real ``celery worker`` process (``--pool solo``: the process that runs the job is
  the one a test kills).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import redis
from kombu import Connection

from common.db import make_engine, session_factory
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from services.app import create_app
from services.local_server import LocalServer
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.api import create_app as search_app
from services.world_model.role import WorldModel
from tests.search_service.databases import create_database, drop_database
from tests.search_service.scripted_site import Script

ROOT = Path(__file__).resolve().parents[2]
BROKER = os.environ.get("WEBSYNTH_TEST_BROKER", "amqp://guest:guest@127.0.0.1:5672//")
REDIS = os.environ.get("WEBSYNTH_TEST_REDIS", "redis://127.0.0.1:6379/0")
API_TOKEN = "search-secret"
MODEL_TOKEN = "model-secret"
FINISHED = {"succeeded", "failed", "cancelled"}


class WorkerProcess:
    """``celery -A services.search.celery_app worker`` on the test's queue, prefetching one message
    (``-c 1``: Celery's default concurrency is the CPU count, also for the solo pool, and a frozen
    worker would hold a second job's message hostage)."""

    def __init__(
        self, env: dict[str, str], queue: str, log_path: Path, pool: tuple[str, ...] = ("solo", "1")
    ) -> None:
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 (closed in stop/kill)
        cmd = [
            sys.executable, "-m", "celery", "-A", "services.search.celery_app", "worker",
            "-Q", queue, "--pool", pool[0], "-c", pool[1], "-n", f"{uuid.uuid4().hex[:8]}@%h",
            "--without-gossip", "--without-mingle", "-l", "INFO",
        ]  # fmt: skip
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT)

    def kill(self) -> None:
        """SIGKILL: no shutdown, no ack, the connection to RabbitMQ just drops."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        self._log.close()

    def stop(self) -> None:
        """Cold shutdown: the test is done with it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGQUIT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@dataclass
class Stack:
    settings: Settings
    env: dict[str, str]
    api: httpx.Client
    script: Script
    tmp: Path
    sessions: Any
    workers: list[WorkerProcess] = field(default_factory=list)
    app: Any = None  # the search API's app (its reconciler loop is ``app.state.reconciler``)

    def start_worker(self, pool: tuple[str, ...] = ("solo", "1")) -> WorkerProcess:
        """A worker process; ``pool`` is Celery's ``--pool`` and ``-c`` (default: one solo slot)."""
        log_path = self.tmp / f"worker{len(self.workers)}.log"
        worker = WorkerProcess(self.env, self.settings.search.queue, log_path, pool)
        self.workers.append(worker)
        return worker

    def submit(self, **body: Any) -> dict[str, Any]:
        response = self.api.post("/v1/jobs", json=body)
        assert response.status_code == 201, response.text
        return response.json()

    def job(self, job_id: str) -> dict[str, Any]:
        response = self.api.get(f"/v1/jobs/{job_id}")
        assert response.status_code == 200, response.text
        return response.json()

    def wait(self, job_id: str, until: Any = None, timeout: float = 60.0) -> dict[str, Any]:
        """Poll the job over REST until ``until(job)`` (default: it has finished)."""
        until = until or (lambda job: job["status"] in FINISHED)
        deadline = time.monotonic() + timeout
        while True:
            job = self.job(job_id)
            if until(job):
                return job
            if time.monotonic() > deadline:
                logs = "\n".join(w.log()[-4000:] for w in self.workers)
                raise AssertionError(f"job {job_id} stuck at {job}\nworker logs:\n{logs}")
            time.sleep(0.05)


def stack_settings(
    db_url: str,
    queue: str,
    namespace: str,
    urls: dict[str, str],
    *,
    redis_url: str = REDIS,
    broker_url: str = BROKER,
    **search: Any,
) -> Settings:
    return Settings(
        database_url=db_url,
        redis_url=redis_url,
        broker_url=broker_url,
        policy={"url": urls["policy"], "auth_token": MODEL_TOKEN},
        world_model={"url": urls["world_model"], "auth_token": MODEL_TOKEN},
        reward={"url": urls["reward"], "auth_token": MODEL_TOKEN},
        search={"queue": queue, "cache_namespace": namespace, "auth_token": API_TOKEN, **search},
    )


def worker_env(settings: Settings) -> dict[str, str]:
    """The same settings as ``WEBSYNTH_*`` variables for the worker process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    env.update(
        WEBSYNTH_DATABASE_URL=settings.database_url,
        WEBSYNTH_REDIS_URL=settings.redis_url,
        WEBSYNTH_BROKER_URL=settings.broker_url,
        PYTHONPATH=str(ROOT),
    )
    for role in ("policy", "world_model", "reward"):
        section = getattr(settings, role)
        env[f"WEBSYNTH_{role.upper()}__URL"] = section.client_url()
        env[f"WEBSYNTH_{role.upper()}__AUTH_TOKEN"] = section.auth_token or ""
    for name, value in settings.search.model_dump().items():
        if value is not None:
            env[f"WEBSYNTH_SEARCH__{name.upper()}"] = str(value)
    return env


def model_services(script: Script, stack: ExitStack) -> dict[str, str]:
    """The three model services on the scripted backend, as real HTTP servers."""
    base = Settings()
    policy_settings = base.policy.model_copy(update={"auth_token": MODEL_TOKEN})
    world_settings = base.world_model.model_copy(update={"auth_token": MODEL_TOKEN})
    world_settings.llm.max_tokens = 100_000  # whole admin pages, several thousand words
    reward_settings = base.reward.model_copy(update={"auth_token": MODEL_TOKEN})
    apps = {
        "policy": create_app(
            "policy", Policy(ScriptedBackend(script.policy), policy_settings), policy_settings
        ),
        "world_model": create_app(
            "world_model", WorldModel(ScriptedBackend(script.world_model), world_settings), world_settings
        ),
        "reward": create_app(
            "reward", Reward(ScriptedBackend(script.reward), reward_settings), reward_settings
        ),
    }
    urls = {}
    for role, app in apps.items():
        server = LocalServer(app).start()
        stack.callback(server.stop)
        urls[role] = server.url
    return urls


def build_stack(
    script: Script,
    tmp: Path,
    exit_stack: ExitStack,
    *,
    db_url: str | None = None,
    redis_url: str = REDIS,
    broker_url: str = BROKER,
    services: dict[str, str] | None = None,
    **search: Any,
) -> Stack:
    """The stack on the machine's servers, or on the ones a fault test started (``db_url`` a
    migrated database, ``redis_url``, ``broker_url``); its own database, queue and keys go afterwards.
    ``services``: role -> URL of a model service the test runs itself (a flaky one, a late one)."""
    if db_url is None:
        db_url = create_database()
        exit_stack.callback(drop_database, db_url)
    queue = f"websynth.test.{uuid.uuid4().hex[:10]}"
    namespace = f"websynth_test_{uuid.uuid4().hex[:10]}"
    exit_stack.callback(_delete_queue, queue, broker_url)
    exit_stack.callback(_delete_keys, namespace, redis_url)
    urls = {**model_services(script, exit_stack), **(services or {})}
    settings = stack_settings(
        db_url, queue, namespace, urls, redis_url=redis_url, broker_url=broker_url, **search
    )
    app = search_app(settings)
    api_server = LocalServer(app).start()
    exit_stack.callback(api_server.stop)
    api = httpx.Client(base_url=api_server.url, headers={"Authorization": f"Bearer {API_TOKEN}"}, timeout=30)
    exit_stack.callback(api.close)
    engine = make_engine(db_url)
    exit_stack.callback(engine.dispose)
    stack = Stack(settings, worker_env(settings), api, script, tmp, session_factory(engine), app=app)
    exit_stack.callback(lambda: [w.stop() for w in stack.workers])
    return stack


def _delete_queue(queue: str, broker_url: str = BROKER) -> None:
    try:
        with Connection(broker_url, connect_timeout=3) as conn:
            conn.default_channel.queue_delete(queue)
    except Exception:
        if broker_url == BROKER:
            raise


def _delete_keys(namespace: str, redis_url: str = REDIS) -> None:
    client = redis.Redis.from_url(redis_url, socket_timeout=3)
    try:
        keys = list(client.scan_iter(match=f"{namespace}:*", count=500))
        if keys:
            client.unlink(*keys)
    except redis.exceptions.ConnectionError:  # a fault test's own Redis, stopped already
        if redis_url == REDIS:
            raise
    finally:
        client.close()


class FakeRestartingService:
    """Answers 503 ``unavailable`` to the requests under ``path`` (single or batch) numbered in
    ``down`` (1-based), as a restarting model server does; every other request reaches ``app``."""

    def __init__(self, app: Any, down: range, path: str = "/v1/propose") -> None:
        self.app, self.down, self.path, self.calls = app, down, path, 0

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and scope["path"].startswith(self.path):
            self.calls += 1
            if self.calls in self.down:
                body = b'{"detail": "restarting", "kind": "unavailable"}'
                length = str(len(body)).encode()
                headers = [(b"content-type", b"application/json"), (b"content-length", length)]
                await send({"type": "http.response.start", "status": 503, "headers": headers})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)
