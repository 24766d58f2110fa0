"""The job lifecycle's guarantees: lease fencing, one transaction per batch, poison jobs."""

from __future__ import annotations

import pytest
from sqlalchemy import select

from common.db import transaction
from common.schemas import Usage
from services.search.jobs import (
    BatchWrite,
    CallRecord,
    ClaimedJob,
    ClaimRefused,
    Job,
    JobLifecycle,
    JobQueries,
    LeaseLost,
    ModelCall,
    Node,
)
from services.search.mcts import BatchReport
from tests.search_service.scripted_site import OBJECTIVE, Site


def new_job(sessions, site: Site) -> str:
    with transaction(sessions) as s:
        job = Job(objective=OBJECTIVE, start_url=site.root_url, start_observation=site.root_page)
        s.add(job)
    return job.id


def one_iteration(store: JobLifecycle, claim: ClaimedJob, iteration: int = 0) -> BatchWrite:
    tree = JobQueries(store.sessions).search_tree(claim.id, claim.objective)
    child = tree.add_child(
        0,
        action="click [12]",
        observation="[1] RootWebArea 'x'",
        url="http://x/",
        score=3,
        reward_value=0.5,
        value=0.5,
        visits=1,
    )
    root = tree.root
    root.visits, root.value, root.expanded = 1, 0.5, True
    report = BatchReport(
        iteration=iteration,
        selected=[0],
        new_nodes=[child],
        updated_nodes=[root],
        usage=Usage(prompt_tokens=10, calls=1),
    )
    return BatchWrite(report, len(tree), 0.5, 1.0, [CallRecord("policy", prompt_tokens=10)])


def test_a_newer_delivery_fences_off_the_old_one(sessions, site: Site) -> None:
    store = JobLifecycle(sessions)
    job_id = new_job(sessions, site)
    old = store.claim(job_id, "worker-a", max_attempts=5)
    new = store.claim(job_id, "worker-b", max_attempts=5)  # e.g. redelivered while "a" looked dead
    assert isinstance(old, ClaimedJob) and isinstance(new, ClaimedJob)
    assert (old.lease, new.lease, new.resumed) == (1, 2, True)

    with pytest.raises(LeaseLost):
        store.save_batch(job_id, old.lease, one_iteration(store, old))
    with sessions() as s:
        assert s.scalars(select(Node.node_index).where(Node.job_id == job_id)).all() == [0]
        assert s.get(Job, job_id).iterations == 0

    store.save_batch(job_id, new.lease, one_iteration(store, new))
    with sessions() as s:
        job = s.get(Job, job_id)
        assert (job.iterations, job.node_count, job.worker_id, job.model_calls) == (1, 2, "worker-b", 1)
        assert s.scalar(select(Node.visits).where(Node.job_id == job_id, Node.node_index == 0)) == 1


def test_a_batch_is_all_or_nothing(sessions, site: Site) -> None:
    store = JobLifecycle(sessions)
    job_id = new_job(sessions, site)
    claim = store.claim(job_id, "w", max_attempts=5)
    store.save_batch(job_id, claim.lease, one_iteration(store, claim))
    # Writing iteration 0's nodes again, as iteration 1, hits UNIQUE(job_id, node_index): nothing of it stays.
    replay = one_iteration(store, claim, iteration=1)
    replay.report.new_nodes[0].id = 1
    replay.report.updated_nodes[0].visits = 99
    # a write takes its rows when it is made (the search goes on changing the tree meanwhile)
    replay = BatchWrite(replay.report, replay.node_count, replay.best_value, 1.0, replay.calls)
    with pytest.raises(Exception, match="uq_nodes_job_id_node_index"):
        store.save_batch(job_id, claim.lease, replay)
    with sessions() as s:
        job = s.get(Job, job_id)
        assert (job.iterations, job.model_calls, job.prompt_tokens) == (1, 1, 10)
        assert s.scalar(select(Node.visits).where(Node.job_id == job_id, Node.node_index == 0)) == 1
        assert len(s.scalars(select(ModelCall).where(ModelCall.job_id == job_id)).all()) == 1
    # The same iteration delivered twice is refused by the counter guard, not applied twice.
    with pytest.raises(LeaseLost):
        store.save_batch(job_id, claim.lease, one_iteration(store, claim, iteration=0))


def test_a_job_that_kills_its_worker_at_one_iteration_is_failed_as_poison(sessions, site: Site) -> None:
    store = JobLifecycle(sessions)
    job_id = new_job(sessions, site)
    for _ in range(3):
        assert isinstance(store.claim(job_id, "w", max_attempts=3), ClaimedJob)
    refused = store.claim(job_id, "w", max_attempts=3)
    assert isinstance(refused, ClaimRefused) and refused.status == "failed"
    with sessions() as s:
        job = s.get(Job, job_id)
    assert job.status == "failed" and "poison: 3 deliveries in a row died at iteration 0" in job.error
    assert [e["event"] for e in job.history] == ["redelivered", "redelivered", "poison"]


def test_deliveries_that_die_after_progress_or_retry_an_outage_are_not_poison(sessions, site: Site) -> None:
    """A bad night (workers killed at random, the database down) is not a bad job."""
    store = JobLifecycle(sessions)
    job_id = new_job(sessions, site)
    claim = store.claim(job_id, "w", max_attempts=2)
    assert isinstance(claim, ClaimedJob)
    # Killed again and again, but each delivery got one iteration further than the one before.
    for iteration in range(4):
        store.save_batch(job_id, claim.lease, one_iteration(store, claim, iteration=iteration))
        claim = store.claim(job_id, "w", max_attempts=2)
        assert isinstance(claim, ClaimedJob), claim
    # Retries after the database failed never count, however many there are at one iteration.
    for _ in range(4):
        claim = store.claim(job_id, "w", max_attempts=2, infra_retry=True)
        assert isinstance(claim, ClaimedJob), claim
    # Two kills in a row at one iteration do.
    assert isinstance(store.claim(job_id, "w", max_attempts=2), ClaimedJob)
    refused = store.claim(job_id, "w", max_attempts=2)
    assert isinstance(refused, ClaimRefused) and "died at iteration 4" in refused.reason


def test_a_stale_message_is_refused_once_the_job_was_re_sent(sessions, site: Site) -> None:
    store = JobLifecycle(sessions)
    job_id = new_job(sessions, site)
    with transaction(sessions) as s:
        s.get(Job, job_id).message_id = "new"
    refused = store.claim(job_id, "w", max_attempts=3, message_id="old")
    assert isinstance(refused, ClaimRefused) and "stale message old" in refused.reason
    with sessions() as s:
        assert (s.get(Job, job_id).status, s.get(Job, job_id).attempts) == ("queued", 0)
    assert isinstance(store.claim(job_id, "w", max_attempts=3, message_id="new"), ClaimedJob)
