"""The ops commands as a user runs them: ``websynth db upgrade``, ``serve search``, ``worker``."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid

import httpx
from kombu import Connection
from sqlalchemy import inspect

from common.db import make_engine, session_factory, transaction
from common.settings import Settings
from services.search.celery_app import enqueue_job, make_celery
from services.search.jobs import Job
from tests.search_service.harness import BROKER, ROOT

CLI = [sys.executable, "-m", "cli.main"]


def env_for(db_url: str, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    env.update(WEBSYNTH_DATABASE_URL=db_url, WEBSYNTH_BROKER_URL=BROKER, PYTHONPATH=str(ROOT))
    return env | extra


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_db_upgrade_migrates_the_configured_database(empty_pg_url: str) -> None:
    done = subprocess.run(
        [*CLI, "db", "upgrade"],
        cwd=ROOT,
        env=env_for(empty_pg_url),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "database at revision head" in done.stdout
    engine = make_engine(empty_pg_url)
    tables = set(inspect(engine).get_table_names())
    assert {"jobs", "nodes", "trajectories", "model_calls", "transitions"} <= tables
    engine.dispose()


def test_serve_search_answers_health_and_requires_the_token(pg_url: str) -> None:
    port = free_port()
    env = env_for(pg_url, WEBSYNTH_SEARCH__AUTH_TOKEN="cli-secret")
    proc = subprocess.Popen(
        [*CLI, "serve", "search", "--port", str(port)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2)
                break
            except httpx.TransportError:
                assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read().decode()
                time.sleep(0.2)
        assert health.json() == {"status": "ok", "role": "search"}
        assert httpx.get(f"http://127.0.0.1:{port}/v1/jobs").status_code == 401
        ok = httpx.get(f"http://127.0.0.1:{port}/v1/jobs", headers={"Authorization": "Bearer cli-secret"})
        assert ok.json()["total"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=15)


def test_worker_command_consumes_the_queue_and_records_a_broken_job_as_failed(pg_url: str) -> None:
    queue = f"websynth.test.{uuid.uuid4().hex[:10]}"
    settings = Settings(database_url=pg_url, broker_url=BROKER, search={"queue": queue})
    sessions = session_factory(make_engine(pg_url))
    with transaction(sessions) as s:
        job = Job(objective="o", start_observation="[1] RootWebArea 'x'", settings={"max_depth": 0})
        s.add(job)
    enqueue_job(make_celery(settings), queue)(job.id)
    env = env_for(pg_url, WEBSYNTH_SEARCH__QUEUE=queue)
    proc = subprocess.Popen(
        [*CLI, "worker", "--pool", "solo"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            with sessions() as s:
                row = s.get(Job, job.id)
            if row.status == "failed":
                break
            assert proc.poll() is None and time.monotonic() < deadline, row.status
            time.sleep(0.2)
        assert "max_depth: Input should be greater than or equal to 1 (got 0)" in row.error
        assert proc.poll() is None  # the worker is still up after the job failed
    finally:
        proc.send_signal(signal.SIGQUIT)
        proc.wait(timeout=20)
        with Connection(BROKER) as conn:
            conn.default_channel.queue_delete(queue)
