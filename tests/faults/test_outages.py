"""Outages of the broker, Redis and PostgreSQL, each on an instance of the test's own.

- Broker permissions revoked: a submit answers 503 naming the broker at once (the publish is
  confirmed or refused, never assumed), the job row is failed with that reason, and once the
  permissions are back ``POST /v1/jobs/{id}/retry`` runs it to the end.
- Redis down: nothing on the submit path or the job's state needs it (no result backend), so
  submits answer quickly and every job still ends, with the tree it would have built with Redis
  up (the tree backs the URL cache).
- PostgreSQL down longer than the worker's retries: the jobs it held stay ``running`` or
  ``queued`` in the database with no message left; when the database is back, the reconciler
  re-sends them and every one ends ``succeeded`` with the tree of an undisturbed same-seed run.
"""

from __future__ import annotations

import time

from tests.faults.infra import OwnPostgres, OwnRedis, OwnVhost
from tests.faults.test_reconciler import events, task
from tests.search_service.scripted_site import Script, Site
from tests.search_service.test_worker import tree_of


def test_a_broker_that_refuses_the_job_gets_a_503_the_row_says_so_and_retry_runs_it(
    fault_stack, vhost: OwnVhost, site: Site
) -> None:
    stack = fault_stack(Script(site), broker_url=vhost.url)
    assert stack.api.post("/v1/jobs", json=task(site, 1)).status_code == 201  # the API's connection is warm
    vhost.revoke()
    started = time.monotonic()
    refused = stack.api.post("/v1/jobs", json=task(site, 2))
    took = time.monotonic() - started
    assert refused.status_code == 503, refused.text
    body = refused.json()
    assert body["kind"] == "queue_unavailable" and vhost.vhost in body["detail"]
    assert took < 15, f"the refused submit took {took:.1f} s"
    job_id = body["detail"].split("first ")[1].split(")")[0]
    job = stack.job(job_id)
    assert job["status"] == "failed" and "could not be queued" in job["error"]
    assert events(job) == ["not_queued"]

    # A retry while the broker still refuses: 503 again, the job stays failed with the reason.
    again = stack.api.post(f"/v1/jobs/{job_id}/retry")
    assert again.status_code == 503 and "not re-queued" in again.json()["detail"]
    assert stack.job(job_id)["status"] == "failed"

    vhost.grant()
    retried = stack.api.post(f"/v1/jobs/{job_id}/retry")
    assert retried.status_code == 200, retried.text
    assert retried.json()["status"] == "queued"
    stack.start_worker()
    done = stack.wait(job_id, timeout=60)
    assert done["status"] == "succeeded" and done["error"] is None
    assert events(done) == ["not_queued", "retried", "not_queued", "retried"]
    # A finished job is not retried.
    conflict = stack.api.post(f"/v1/jobs/{job_id}/retry")
    assert conflict.status_code == 409 and "succeeded" in conflict.json()["detail"]


def test_with_redis_down_submits_answer_quickly_and_every_job_ends(
    fault_stack, own_redis: OwnRedis, site: Site
) -> None:
    stack = fault_stack(Script(site), redis_url=own_redis.url)
    own_redis.stop()
    latencies, ids = [], []
    for seed in (1, 2, 3):
        started = time.monotonic()
        ids.append(stack.submit(**task(site, seed))["id"])
        latencies.append(time.monotonic() - started)
    assert max(latencies) < 5, latencies
    stack.start_worker()
    done = [stack.wait(j, timeout=90) for j in ids]
    assert [d["status"] for d in done] == ["succeeded"] * 3
    # The tree stood in for the cache (same URL, same page): the trees are those of runs with Redis up.
    own_redis.start()
    for job_id, seed in zip(ids, (1, 2, 3), strict=True):
        reference = stack.submit(**task(site, seed))["id"]
        assert stack.wait(reference, timeout=60)["status"] == "succeeded"
        assert tree_of(stack, job_id) == tree_of(stack, reference)


def test_jobs_stranded_by_a_postgres_outage_are_requeued_when_it_is_back_and_finish(
    fault_stack, own_postgres: OwnPostgres, site: Site
) -> None:
    # The worker retries a job whose database is down after 0.2, 0.4, ... 3.2 s (5 retries): the
    # outage below lasts until one job's retries are spent, so only the reconciler can bring it back.
    stack = fault_stack(Script(site, delay_s={"policy": 0.2}), db_url=own_postgres.url, outage_backoff_s=0.2)
    ids = [stack.submit(**task(site, seed, iterations=8))["id"] for seed in (1, 2, 3)]
    worker = stack.start_worker()
    stack.wait(ids[0], until=lambda job: job["iterations"] >= 2, timeout=60)
    own_postgres.stop()
    deadline = time.monotonic() + 60
    while "raised unexpected" not in worker.log():  # a job's retries are spent: its task failed
        assert time.monotonic() < deadline, worker.log()[-3000:]
        time.sleep(0.2)
    own_postgres.start()
    done = [stack.wait(j, timeout=120) for j in ids]
    assert [d["status"] for d in done] == ["succeeded"] * 3, [d["error"] for d in done]
    # the job whose task failed had no message left: the reconciler re-sent it, saying why
    requeued = [d for d in done if "requeued" in events(d)]
    assert requeued, [d["history"] for d in done]
    reasons = [e["reason"] for d in requeued for e in d["history"] if e["event"] == "requeued"]
    assert all("lease expired" in r or "queued without a broker message" in r for r in reasons), reasons
    for job_id, seed in zip(ids, (1, 2, 3), strict=True):
        reference = stack.submit(**task(site, seed, iterations=8))["id"]
        assert stack.wait(reference, timeout=60)["status"] == "succeeded"
        assert tree_of(stack, job_id) == tree_of(stack, reference)
