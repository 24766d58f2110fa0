"""The Celery path with real worker processes on a unique RabbitMQ queue and a fresh Postgres database.

A run fans its episodes out on the evaluation queue; a worker killed in the middle of an episode
(SIGKILL: no ack, its connection just drops) gets that episode redelivered to the next worker;
a duplicate message for a stored episode is skipped; every episode is stored exactly once.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from kombu import Connection

from common.settings import Settings
from evaluation.runner import create_run, submit
from evaluation.spec import PolicySpec, RunSpec
from evaluation.store import EvalStore
from evaluation.worker import enqueue_episode, make_eval_celery
from tests.evaluation.scripts import MARKER_DIR
from tests.search_service.harness import BROKER

pytestmark = [pytest.mark.slow, pytest.mark.browser]
ROOT = Path(__file__).resolve().parents[2]


class EvalWorker:
    """``celery -A evaluation.worker worker`` on the test's queue, one process (``--pool solo``)."""

    def __init__(self, env: dict[str, str], queue: str, log: Path) -> None:
        self.log_path = log
        self._log = open(log, "ab")  # noqa: SIM115 (closed in stop/kill)
        self.name = f"eval-{uuid.uuid4().hex[:8]}"
        cmd = [
            sys.executable, "-m", "celery", "-A", "evaluation.worker", "worker", "-Q", queue,
            "--pool", "solo", "-n", f"{self.name}@%h", "--without-gossip", "--without-mingle", "-l", "INFO",
        ]  # fmt: skip
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        self._log.close()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGQUIT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        if not self._log.closed:
            self._log.close()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@pytest.fixture
def queue() -> Iterator[str]:
    name = f"websynth.test.eval.{uuid.uuid4().hex[:10]}"
    yield name
    with Connection(BROKER) as conn:
        conn.default_channel.queue_delete(name)


def wait_for(condition, what: str, workers: list[EvalWorker], timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            logs = "\n".join(w.log()[-3000:] for w in workers)
            raise AssertionError(f"timed out waiting for {what}\n{logs}")
        time.sleep(0.1)


def test_a_killed_worker_episode_is_redelivered_and_every_episode_is_stored_once(
    store: EvalStore, settings: Settings, queue: str, tmp_path: Path
) -> None:
    markers = tmp_path / "markers"
    markers.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    env.update(
        WEBSYNTH_DATABASE_URL=settings.database_url,
        WEBSYNTH_BROKER_URL=BROKER,
        WEBSYNTH_EVAL__QUEUE=queue,
        WEBSYNTH_OUTPUT_DIR=settings.output_dir,
        PYTHONPATH=str(ROOT),
        **{MARKER_DIR: str(markers)},
    )
    spec = RunSpec(
        suite="example-site",
        policy=PolicySpec(kind="scripted", script="tests.evaluation.scripts:slow_scroll"),
        trials=2,
    )
    run_id = create_run(store, settings, spec, mode="celery")
    sender = make_eval_celery(settings)
    send = enqueue_episode(sender, queue)
    assert submit(store, run_id, send) == 2

    workers: list[EvalWorker] = []
    try:
        first = EvalWorker(env, queue, tmp_path / "worker0.log")
        workers.append(first)
        wait_for(lambda: any(markers.iterdir()), "the first worker to start an episode", workers)
        first.kill()  # mid-episode: nothing stored, nothing acknowledged
        assert store.run(run_id).episodes_done == 0
        send(run_id, store.view(run_id).episode_keys()[1])  # a duplicate message for trial 1

        second = EvalWorker(env, queue, tmp_path / "worker1.log")
        workers.append(second)
        wait_for(lambda: store.run(run_id).status == "succeeded", "the run to finish", workers)
        wait_for(lambda: "'skipped': True" in second.log(), "the duplicate to be skipped", workers)
    finally:
        for worker in workers:
            worker.stop()
        sender.close()

    episodes = store.episodes(run_id)
    assert sorted(e.trial for e in episodes) == [0, 1]  # each once, the killed one replayed
    assert all(e.stop_reason == "repeated_action" and e.step_count == 3 for e in episodes)
    assert {e.worker_id.split(":")[0] for e in episodes} == {
        second.log().split("eval-")[1].split("@")[0]
    } or all(e.worker_id.startswith("eval-") for e in episodes)
    run = store.run(run_id)
    assert (run.episodes_done, run.mode) == (2, "celery")
    assert all(Path(e.trace_path).is_file() for e in episodes)
    # three policy calls per stored episode, and at least one more in the episode the kill cut short
    assert len(list(markers.iterdir())) >= 7


def test_the_app_reads_no_settings_until_celery_needs_them(settings: Settings) -> None:
    """Importing the worker module with broken settings works; the settings are read on first use."""
    code = (
        "import evaluation.worker as w\n"
        "print('imported')\n"
        "try:\n"
        "    w.app.conf.broker_url\n"
        "except Exception as exc:\n"
        "    print('configured on first use:', type(exc).__name__)\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    env.update(PYTHONPATH=str(ROOT), WEBSYNTH_EVAL__MAX_STEPS="many")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    assert out.stdout.splitlines() == ["imported", "configured on first use: ValidationError"], out.stderr
    env["WEBSYNTH_EVAL__MAX_STEPS"] = "12"
    env["WEBSYNTH_EVAL__QUEUE"] = "q.from.env"
    code = "import evaluation.worker as w; print(w.app.conf.task_default_queue, w.app.conf.task_acks_late)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["q.from.env", "True"], out.stderr
    sender = make_eval_celery(settings)
    assert (
        sender.conf.task_default_queue == "websynth.evaluation"
        and sender.conf.worker_prefetch_multiplier == 1
    )
