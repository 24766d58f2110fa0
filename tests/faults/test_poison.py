"""A bad night is not a bad job: workers killed again and again while the job makes progress.

The job's worker is SIGKILLed each time the job has committed another batch, more times than
``search.max_attempts``; each delivery got further than the one before, so none counts towards
poison and the job ends ``succeeded`` with the tree of an undisturbed same-seed run. (A job that
dies at the same iteration every time is failed as poison: ``tests/search_service/test_lifecycle``.)
"""

from __future__ import annotations

from tests.faults.infra import OwnVhost
from tests.faults.test_reconciler import events, task
from tests.search_service.scripted_site import Script, Site
from tests.search_service.test_worker import tree_of


def test_a_job_whose_workers_are_killed_after_each_batch_is_not_poison(
    fault_stack, vhost: OwnVhost, site: Site
) -> None:
    stack = fault_stack(Script(site, delay_s={"policy": 0.3}), broker_url=vhost.url, max_attempts=2)
    job_id = stack.submit(**task(site, 5, iterations=10))["id"]
    reached = 0
    for _ in range(3):  # three kills: over max_attempts=2 deliveries, which failed it before
        worker = stack.start_worker()
        job = stack.wait(job_id, until=lambda j, r=reached: j["iterations"] > r or j["status"] == "succeeded")
        assert job["status"] == "running", job
        reached = job["iterations"]
        worker.kill()
    stack.start_worker()
    done = stack.wait(job_id, timeout=90)
    assert (done["status"], done["iterations"]) == ("succeeded", 10), done["error"]
    assert done["attempts"] == 4 and events(done).count("redelivered") == 3
    reference = stack.submit(**task(site, 5, iterations=10))["id"]
    assert stack.wait(reference, timeout=60)["status"] == "succeeded"
    assert tree_of(stack, job_id) == tree_of(stack, reference)
