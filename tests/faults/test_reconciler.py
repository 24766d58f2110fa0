"""The reconciler: jobs the database shows queued or running whose broker message is gone are re-sent.

Faults on the test's own RabbitMQ vhost: the broker loses the waiting messages (a purge, as a
restart without persistence does), and a worker freezes mid-job (SIGSTOP: its connection stays
open, so RabbitMQ never redelivers). In both cases every job still ends ``succeeded`` with the tree
of an undisturbed same-seed run, and its history says what happened.
"""

from __future__ import annotations

import signal
import time

from kombu import Connection

from tests.faults.infra import GRACE_S, OwnVhost
from tests.search_service.scripted_site import OBJECTIVE, Script, Site
from tests.search_service.test_worker import tree_of


def task(site: Site, seed: int, iterations: int = 6) -> dict:
    return {
        "objective": OBJECTIVE,
        "start_url": site.root_url,
        "observation": site.root_page,
        "iterations": iterations,
        "seed": seed,
        "parallel": 2,
    }


def events(job: dict) -> list[str]:
    return [e["event"] for e in job["history"]]


def test_queued_jobs_whose_messages_the_broker_lost_are_requeued_and_finish(
    fault_stack, vhost: OwnVhost, site: Site
) -> None:
    stack = fault_stack(Script(site), broker_url=vhost.url)
    lost = [stack.submit(**task(site, seed))["id"] for seed in (1, 2, 3)]
    with Connection(vhost.url) as conn:
        assert conn.default_channel.queue_purge(stack.settings.search.queue) == 3  # the broker lost them
    control = stack.submit(**task(site, 4))["id"]  # its message is still waiting
    past_grace = time.monotonic() + GRACE_S

    # Past the grace period, with a message waiting in the queue, nothing is re-sent: the queue is
    # not empty, so a queued job's message may still be in it. Two sweeps that began once the grace
    # period was over must have looked at the jobs.
    loop = stack.app.state.reconciler
    while time.monotonic() < past_grace:
        time.sleep(0.1)
    swept = loop.sweeps
    while loop.sweeps < swept + 2:
        assert time.monotonic() < past_grace + 30, "the reconciler stopped sweeping"
        time.sleep(0.05)
    assert all(stack.job(j)["requeues"] == 0 for j in [*lost, control])

    stack.start_worker()
    done = {j: stack.wait(j, timeout=90) for j in [*lost, control]}
    assert {j: d["status"] for j, d in done.items()} == dict.fromkeys(done, "succeeded")
    assert done[control]["requeues"] == 0 and "requeued" not in events(done[control])
    for job_id in lost:
        job = done[job_id]
        assert job["requeues"] == 1 and events(job) == ["requeued"]
        assert "queued without a broker message" in job["history"][0]["reason"]

    # The re-sent jobs built exactly the trees of undisturbed runs of the same tasks and seeds.
    references = {j: stack.submit(**task(site, seed))["id"] for j, seed in zip(lost, (1, 2, 3), strict=True)}
    for job_id, reference in references.items():
        assert stack.wait(reference, timeout=60)["status"] == "succeeded"
        assert tree_of(stack, job_id) == tree_of(stack, reference)
    assert tree_of(stack, lost[0]) != tree_of(stack, lost[1])  # the seeds matter: the check can fail


def test_a_running_job_whose_worker_froze_is_requeued_after_its_lease_and_the_frozen_worker_is_fenced(
    fault_stack, vhost: OwnVhost, site: Site
) -> None:
    script = Script(site, hold_policy_call=3)
    stack = fault_stack(script, broker_url=vhost.url)
    frozen = stack.start_worker()
    job_id = stack.submit(**task(site, 7, iterations=8))["id"]
    assert script.held.wait(60), frozen.log()[-3000:]
    frozen.proc.send_signal(signal.SIGSTOP)  # alive to RabbitMQ, silent to the database
    try:
        script.release.set()
        requeued = stack.wait(job_id, until=lambda job: job["requeues"] == 1, timeout=30)
        assert requeued["status"] == "queued"
        assert "lease expired" in requeued["history"][-1]["reason"]
        stack.start_worker()
        done = stack.wait(job_id, timeout=60)
    finally:
        frozen.proc.send_signal(signal.SIGCONT)
    assert (done["status"], done["iterations"]) == ("succeeded", 8)
    # the frozen delivery's calls that had returned, if any, are lost spend (tests/faults/test_lost_spend.py)
    assert [e for e in events(done) if e != "lost_spend"] == ["requeued"], done["history"]
    assert ("lost_spend" in events(done)) == (done["cost"]["lost_tokens"] > 0)

    # The thawed worker lost its lease: its delivery ends without writing, and the tree is the reference's.
    after = tree_of(stack, job_id)
    deadline = time.monotonic() + 30
    while "'status': 'lease_lost'" not in frozen.log():
        assert time.monotonic() < deadline, frozen.log()[-3000:]
        time.sleep(0.1)
    assert tree_of(stack, job_id) == after
    assert stack.job(job_id)["status"] == "succeeded"
    reference = stack.submit(**task(site, 7, iterations=8))["id"]
    assert stack.wait(reference, timeout=60)["status"] == "succeeded"
    assert tree_of(stack, reference) == after
