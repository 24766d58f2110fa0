"""Two ``websynth worker`` processes on one host both run (the README: "as many as you like").

Found by following the README: the default node name was ``search@<host>`` for every worker, so
the second one on a machine died at start with a RESOURCE_LOCKED traceback from RabbitMQ (the
node's control queue is exclusive to the first).
"""

from __future__ import annotations

import re
import signal
import subprocess
import time
import uuid
from pathlib import Path

from kombu import Connection

from tests.search_service.test_cli import BROKER, CLI, ROOT, env_for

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
        time.sleep(1.0)  # the second worker's control queue is declared around "ready"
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
