"""A worker stays up when one of its prefork pool processes is killed while the pool starts.

Celery stops a worker for good when a pool process has exited by the time the pool started
("Could not start worker processes"); ``services.search.pool.ResilientTaskPool`` replaces it
instead. A pool child is SIGKILLed the moment it appears; the worker must stay up, refill its
pool and run a job.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from tests.faults.infra import OwnVhost
from tests.faults.test_reconciler import task
from tests.search_service.scripted_site import Script, Site


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def test_a_pool_process_killed_at_start_is_replaced_and_the_worker_runs_jobs(
    fault_stack, vhost: OwnVhost, site: Site
) -> None:
    stack = fault_stack(Script(site), broker_url=vhost.url)
    worker = stack.start_worker(pool=("prefork", "2"))
    deadline = time.monotonic() + 60
    while not (kids := children(worker.proc.pid)):
        assert time.monotonic() < deadline and worker.proc.poll() is None, worker.log()[-3000:]
        time.sleep(0.01)
    os.kill(kids[0], signal.SIGKILL)

    job_id = stack.submit(**task(site, 2))["id"]
    done = stack.wait(job_id, timeout=90)
    assert done["status"] == "succeeded"
    assert worker.proc.poll() is None, worker.log()[-3000:]  # still up
    assert "Could not start worker processes" not in worker.log()
    assert len(children(worker.proc.pid)) >= 2  # the pool is whole again
