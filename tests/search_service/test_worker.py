"""The worker under stress: SIGKILL mid-iteration, cooperative cancel, failing model services, broken jobs."""

from __future__ import annotations

from collections import Counter

from sqlalchemy import select

from common.db import transaction
from services.search.celery_app import enqueue_job, make_celery
from services.search.jobs import Job, ModelCall, Node
from tests.search_service.scripted_site import OBJECTIVE, Script, Site

TREE_FIELDS = (
    "node_index", "parent_index", "depth", "action", "reasoning", "observation", "url", "score", "reason",
    "reward_value", "value", "visits", "terminal", "terminal_reason", "expanded", "unexpandable_reason",
)  # fmt: skip


def tree_of(stack, job_id: str) -> list[tuple]:
    with stack.sessions() as s:
        rows = s.scalars(select(Node).where(Node.job_id == job_id).order_by(Node.node_index)).all()
    return [tuple(getattr(r, f) for f in TREE_FIELDS) for r in rows]


def test_sigkilled_worker_mid_batch_job_resumes_with_the_identical_tree(make_stack, site: Site) -> None:
    script = Script(site, hold_policy_call=4)  # the 4th policy call blocks until released
    stack = make_stack(script)
    first = stack.start_worker()
    task = {
        "objective": OBJECTIVE,
        "start_url": site.root_url,
        "observation": site.root_page,
        "iterations": 8,
        "seed": 11,
        "parallel": 4,
    }
    job_id = stack.submit(**task)["id"]

    assert script.held.wait(60), first.log()[-3000:]
    # batch 1 (the root) and batch 2 (its two children that are not a stop) are committed; batch
    # 2's commit runs beside batch 3's calls, so it may land a moment after the held call came
    mid = stack.wait(job_id, until=lambda job: job["iterations"] == 3, timeout=20)
    assert (mid["status"], mid["attempts"]) == ("running", 1)
    before_kill = tree_of(stack, job_id)
    assert len(before_kill) == mid["nodes"] > 1

    first.kill()  # in the middle of batch 3: nothing of it is committed
    script.release.set()
    stack.start_worker()
    done = stack.wait(job_id)
    assert (done["status"], done["stop_reason"], done["iterations"]) == ("succeeded", "iterations", 8)
    assert done["attempts"] == 2  # RabbitMQ redelivered the unacknowledged job to the new worker
    calls_resumed = len(script.policy_pages)

    resumed = tree_of(stack, job_id)
    assert [n[0] for n in resumed] == list(range(len(resumed)))  # no gap, no duplicate
    assert len(resumed) == done["nodes"]
    assert [n[:3] for n in resumed[: len(before_kill)]] == [n[:3] for n in before_kill]

    # An uninterrupted run of the same task and seed builds exactly the same tree.
    reference_id = stack.submit(**task)["id"]
    reference = stack.wait(reference_id)
    assert (reference["status"], reference["attempts"]) == ("succeeded", 1)
    assert tree_of(stack, reference_id) == resumed
    assert reference["cost"]["total_tokens"] == done["cost"]["total_tokens"]
    # The killed delivery's unfinished batch is the only extra work: the killed job asked the
    # policy about every page the reference did, plus at most one batch (W leaves x 3 rounds).
    killed, uninterrupted = (
        Counter(script.policy_pages[:calls_resumed]),
        Counter(script.policy_pages[calls_resumed:]),
    )
    assert not uninterrupted - killed and 0 < (killed - uninterrupted).total() <= 4 * 3


def test_cancel_stops_a_running_job_after_its_batch_and_a_queued_job_never_starts(
    make_stack, site: Site
) -> None:
    script = Script(site, hold_policy_call=2)
    stack = make_stack(script)
    task = {
        "objective": OBJECTIVE,
        "start_url": site.root_url,
        "observation": site.root_page,
        "iterations": 30,
        "parallel": 4,
    }
    queued = stack.submit(**task)["id"]
    cancelled = stack.api.post(f"/v1/jobs/{queued}/cancel").json()
    assert (cancelled["status"], cancelled["stop_reason"]) == ("cancelled", "cancelled")

    running = stack.submit(**task)["id"]
    stack.start_worker()
    assert script.held.wait(60), stack.workers[0].log()[-3000:]  # the queued job came first and was skipped
    answer = stack.api.post(f"/v1/jobs/{running}/cancel")
    assert answer.status_code == 200
    assert (answer.json()["status"], answer.json()["cancel_requested"]) == ("running", True)
    script.release.set()

    done = stack.wait(running)
    assert (done["status"], done["stop_reason"]) == ("cancelled", "cancelled")
    # batch 2 (the root's two children that are not a stop) was in flight: it finished and was
    # kept, and no third batch began
    assert done["iterations"] == 3
    assert len(tree_of(stack, running)) == done["nodes"] > 1
    assert stack.api.get(f"/v1/jobs/{running}/trajectories").json()["items"] == []

    never_ran = stack.job(queued)
    assert (never_ran["status"], never_ran["attempts"], never_ran["nodes"]) == ("cancelled", 0, 0)
    assert tree_of(stack, queued) == []
    again = stack.api.post(f"/v1/jobs/{running}/cancel")
    assert again.status_code == 409 and "already finished" in again.json()["detail"]


def test_failing_model_calls_are_recorded_and_a_broken_job_fails_without_taking_the_worker_down(
    make_stack, site: Site
) -> None:
    orders, p418 = (
        next(u for u in site.pages if u.endswith("/sales/order/")),
        next(u for u in site.pages if u.endswith("/id/418/")),
    )
    # The world model writes prose instead of a page for the orders grid; the reward backend is
    # down for product 418.
    stack = make_stack(Script(site, garbage_urls={orders}, failing_urls={p418}))
    with transaction(stack.sessions) as s:
        broken = Job(objective=OBJECTIVE, start_observation=site.root_page, settings={"k": 0})
        s.add(broken)
    enqueue_job(make_celery(stack.settings), stack.settings.search.queue)(broken.id)
    job_id = stack.submit(
        objective=OBJECTIVE, start_url=site.root_url, observation=site.root_page, iterations=12, seed=3
    )["id"]
    stack.start_worker()

    failed = stack.wait(broken.id)
    assert failed["status"] == "failed" and "k: Input should be greater than or equal to 1" in failed["error"]
    done = stack.wait(job_id)  # the same worker process went on to the next job
    assert stack.workers[0].proc.poll() is None
    assert done["status"] == "succeeded" and done["iterations"] == 12

    with stack.sessions() as s:
        calls = s.scalars(select(ModelCall).where(ModelCall.job_id == job_id)).all()
        nodes = s.scalars(select(Node).where(Node.job_id == job_id)).all()
    malformed = [c for c in calls if c.outcome == "malformed"]
    errors = [c for c in calls if c.outcome == "error"]
    assert malformed and all(c.role == "world_model" and "no usable page" in c.error for c in malformed)
    assert errors and all(c.role == "reward" and "backend" in c.error for c in errors)
    assert done["cost"]["model_failures"] == len(malformed) + len(errors)
    assert done["cost"]["model_calls"] == len(calls)
    assert done["cost"]["by_role"]["world_model"]["failures"] == len(malformed)
    failed_nodes = [n for n in nodes if n.terminal_reason == "failed"]
    assert {n.reason.split(":")[0] for n in failed_nodes} == {"world model failed", "reward model failed"}
    assert all(n.visits == 0 for n in failed_nodes)
    assert any(n.url == p418 for n in failed_nodes)
