"""The task that runs a search job (the Celery app is ``services.search.celery_app``)."""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from celery import Task
from celery.signals import worker_process_init

from common.settings import get_settings
from services.search.celery_app import TASK_NAME, app

# Imported when the worker boots, not at its first job: a delivery claims its job at once, well
# inside the reconciler's grace period for a message a worker has taken off the queue.
from services.search.environment import job_environment
from services.search.runner import run_job

log = logging.getLogger(__name__)

INFRA_RETRIES = 5  # retries of a job whose database was unreachable (then the reconciler's turn)
INFRA_RETRY_MAX_DELAY_S = 60.0


@worker_process_init.connect
def _fresh_process(**_: Any) -> None:
    """A prefork child must not reuse the parent's database connections."""
    from services.search.environment import reset_process_state

    reset_process_state()


@app.task(bind=True, name=TASK_NAME, acks_late=True, reject_on_worker_lost=True, max_retries=INFRA_RETRIES)
def run_job_task(self: Task, job_id: str) -> dict[str, Any]:
    """Run (or resume) one job to its end.

    A job's own problems (bad settings, failing models, a bug in the search) are recorded on the
    job by ``run_job`` and end the task normally. What escapes ``run_job`` is the database itself
    failing (it could not even record the error): the task is retried later (after
    ``search.outage_backoff_s``, doubling, at most a minute) and the job resumes. Once the retries
    are spent the job's row still says ``queued`` or ``running``: the reconciler re-sends it when
    the database is back (``services.search.jobs.reconciler``).
    """
    redelivered = bool((self.request.delivery_info or {}).get("redelivered"))
    worker_id = f"{self.request.hostname}:{self.request.id}"
    run = run_job(
        job_id,
        job_environment(get_settings()),
        worker_id=worker_id,
        message_id=self.request.id,
        infra_retry=bool(self.request.retries),  # a retry after the database failed is not a kill
    )
    try:
        result = asyncio.run(run)
    except Exception as exc:
        log.exception("job %s: could not run or record it; retrying", job_id)
        delay = min(get_settings().search.outage_backoff_s * 2**self.request.retries, INFRA_RETRY_MAX_DELAY_S)
        raise self.retry(exc=exc, countdown=delay) from exc
    return {
        "job_id": job_id,
        "status": result.status,
        "stop_reason": result.stop_reason,
        "iterations_run": result.iterations_run,
        "redelivered": redelivered,
    }
