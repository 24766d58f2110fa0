"""The ops commands as a user runs them: ``websynth db upgrade``, ``serve search``, ``worker`` (two on
one host), and what they say when the database or broker is not there.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import httpx
from fastapi.testclient import TestClient
from kombu import Connection
from sqlalchemy import inspect

from common.db import make_engine, session_factory, transaction
from common.settings import Settings
from services.search.api import create_app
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


READY = re.compile(r"(\S+@\S+) ready\.")


def _wait_ready(proc: subprocess.Popen[bytes], log: Path, deadline: float) -> str:
    while True:
        found = READY.search(log.read_text(errors="replace"))
        if found:
            return found.group(1)
        assert proc.poll() is None, f"worker exited with {proc.returncode}:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < deadline, log.read_text()[-3000:]
        time.sleep(0.2)


def test_two_workers_on_one_host_get_distinct_names_and_both_stay_up(tmp_path: Path) -> None:
    queue = f"websynth.test.{uuid.uuid4().hex[:10]}"
    env = env_for(f"sqlite:///{tmp_path / 'jobs.db'}", WEBSYNTH_SEARCH__QUEUE=queue)
    procs, logs = [], []
    try:
        for i in range(2):
            log = tmp_path / f"worker{i}.log"
            logs.append(log)
            with log.open("wb") as out:
                procs.append(subprocess.Popen([*CLI, "worker", "--pool", "solo"], cwd=ROOT, env=env,
                                              stdout=out, stderr=subprocess.STDOUT))  # fmt: skip
        deadline = time.monotonic() + 60
        names = [_wait_ready(p, log, deadline) for p, log in zip(procs, logs, strict=True)]
        # the control queue is declared around "ready": wait until both workers answer a ping on it
        app = make_celery(Settings(_env_file=None, broker_url=BROKER, search={"queue": queue}))
        answered: set[str] = set()
        while answered != set(names):
            assert time.monotonic() < deadline, f"only {answered} answered a ping"
            answered |= {name for reply in app.control.ping(destination=names, timeout=0.5) for name in reply}
        assert all(p.poll() is None for p in procs), [log.read_text()[-2000:] for log in logs]
        assert len(set(names)) == 2 and all(n.startswith("search-") for n in names)
        assert not any("RESOURCE_LOCKED" in log.read_text() for log in logs)
    finally:
        for p in procs:
            p.send_signal(signal.SIGQUIT)
        for p in procs:
            p.wait(timeout=20)
        with Connection(BROKER) as conn:
            conn.default_channel.queue_delete(queue)


ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432"
PAGE = "Tab 0 (current): X\n\n[1] RootWebArea 'X' focused: True\n\t[2] link 'Home'"


def _missing_db_url() -> str:
    return f"{ADMIN}/websynth_test_absent_{uuid.uuid4().hex[:10]}"


def test_db_upgrade_of_a_missing_database_names_it_and_what_to_do() -> None:
    url = _missing_db_url()
    done = subprocess.run([*CLI, "db", "upgrade", "--url", url], cwd=ROOT, env=env_for(url),
                          capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    name = url.rsplit("/", 1)[1]
    assert f"cannot use the database {url}" in done.stderr
    assert f'database "{name}" does not exist' in done.stderr
    assert "createdb" in done.stderr


def _api(url: str) -> TestClient:
    return TestClient(create_app(Settings(_env_file=None, database_url=url, search={"queue": "unused"})))


def test_the_api_over_a_missing_database_answers_503_with_the_reason() -> None:
    url = _missing_db_url()
    with _api(url) as client:
        listed = client.get("/v1/jobs")
        submitted = client.post("/v1/jobs", json={"objective": "o", "observation": PAGE, "start_url": "http://x/"})
    for answer in (listed, submitted):
        assert answer.status_code == 503, answer.text
        assert answer.json()["kind"] == "unavailable"
        assert f"cannot use the database {url}" in answer.json()["detail"]


def test_the_api_over_an_unmigrated_database_says_to_run_db_upgrade(empty_pg_url: str) -> None:
    with _api(empty_pg_url) as client:
        answer = client.get("/v1/jobs/some-id")
    assert answer.status_code == 503, answer.text
    assert "has no WebSynthesis tables: run `websynth db upgrade`" in answer.json()["detail"]
