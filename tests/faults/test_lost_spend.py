"""A killed batch's model spend is counted: calls are recorded as they return, not at the commit.

The worker is SIGKILLed in the middle of a batch, once some of that batch's calls have returned
(the job's row shows them as pending spend). The resumed job's tree and committed tokens equal an
undisturbed same-seed run's (the budget it searched with is unchanged), while its cost also shows
the killed batch's tokens as lost, exactly what was pending when the worker died, and its history
says so.
"""

from __future__ import annotations

from services.search.jobs import Job
from tests.faults.test_reconciler import events
from tests.search_service.scripted_site import OBJECTIVE, Script, Site
from tests.search_service.test_worker import tree_of


def test_a_batch_killed_mid_way_counts_its_spend_as_lost_and_leaves_the_budget_as_a_same_seed_run(
    fault_stack, site: Site
) -> None:
    # the 5th policy call, batch 3's second, blocks until released; the 4th has returned before it
    script = Script(site, hold_policy_call=5)
    stack = fault_stack(script)
    task = {
        "objective": OBJECTIVE,
        "start_url": site.root_url,
        "observation": site.root_page,
        "iterations": 8,
        "seed": 11,
        "parallel": 4,
    }
    first = stack.start_worker()
    job_id = stack.submit(**task)["id"]
    assert script.held.wait(60), first.log()[-3000:]
    # batches 1 and 2 are committed (batch 2's commit runs beside batch 3's calls, so it may land
    # a moment after the held call came); the calls of batch 3 that returned are pending
    mid = stack.wait(job_id, until=lambda j: j["iterations"] == 3 and j["cost"]["pending_tokens"] > 0)
    assert mid["cost"]["lost_tokens"] == 0

    first.kill()
    killed = stack.job(job_id)["cost"]  # what the dead delivery recorded before it died
    with stack.sessions() as session:
        pending_calls = session.get(Job, job_id).pending_calls
    assert killed["pending_tokens"] >= mid["cost"]["pending_tokens"] > 0 and pending_calls > 0
    script.release.set()
    stack.start_worker()
    done = stack.wait(job_id)
    assert (done["status"], done["iterations"]) == ("succeeded", 8), done["error"]
    assert done["attempts"] >= 2  # redelivered by RabbitMQ (and maybe re-queued by the fast reconciler)

    reference = stack.wait(stack.submit(**task)["id"])
    assert reference["status"] == "succeeded"
    assert tree_of(stack, job_id) == tree_of(stack, reference["id"])
    cost, same_seed = done["cost"], reference["cost"]
    assert cost["total_tokens"] == same_seed["total_tokens"]  # the budget the search counted
    assert (cost["lost_tokens"], cost["lost_calls"]) == (killed["pending_tokens"], pending_calls)
    assert cost["pending_tokens"] == 0 and same_seed["lost_tokens"] == same_seed["pending_tokens"] == 0
    assert cost["spent_tokens"] == cost["total_tokens"] + cost["lost_tokens"] > same_seed["spent_tokens"]
    assert same_seed["spent_tokens"] == same_seed["total_tokens"]
    assert "lost_spend" in events(done) and "lost_spend" not in events(reference)
