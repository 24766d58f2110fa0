"""The Celery app and the one task that runs a search job: ``celery -A services.search.worker worker``.

Delivery is at least once, and a job is safe to deliver twice:

- ``acks_late`` + ``reject_on_worker_lost``: the message is acknowledged only when the task has
  returned, so a worker that dies (SIGKILL, OOM, a lost machine) leaves it unacknowledged.
- The broker is RabbitMQ: it returns an unacknowledged message to the queue the moment the dead
  worker's connection drops, and another worker gets it at once. (A Redis broker would hold it for
  the whole visibility timeout, which must exceed the longest job: hours of a stalled job.)
- ``visibility_timeout`` is still set, from ``search.visibility_timeout_s``, in all three places
  Celery reads it (celery#7651): it is what a Redis or SQS broker uses, and it must be longer than
  the longest job or a healthy job would be handed to a second worker while still running. On
  RabbitMQ the equivalent is the server's ``consumer_timeout`` (30 min by default in 3.8.15+): set
  it above the longest job in ``rabbitmq.conf`` as well.
- ``worker_prefetch_multiplier=1``: a worker holds only the job it runs, so a long job never keeps
  a queued one waiting behind it while other workers are idle.
- The redelivered job resumes from the tree in the database (``services.search.runner``), and a
  worker that lost its lease to a newer delivery stops writing (``services.search.jobs.lifecycle``).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from celery import Celery, Task
from celery.signals import worker_process_init

from common.settings import Settings, get_settings

log = logging.getLogger(__name__)

TASK_NAME = "websynth.search.run_job"
INFRA_RETRIES = 5  # retries of a job whose database was unreachable
INFRA_RETRY_DELAY_S = 30


def make_celery(settings: Settings) -> Celery:
    """A Celery app for ``settings``; the API uses one to send jobs, the worker to run them."""
    vt = settings.search.visibility_timeout_s
    app = Celery("websynth", broker=settings.broker_url, backend=settings.redis_url)
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_default_queue=settings.search.queue,
        task_serializer="json",
        accept_content=["json"],
        result_serializer="json",
        result_expires=24 * 3600,
        task_track_started=True,
        broker_connection_retry_on_startup=True,
        worker_cancel_long_running_tasks_on_connection_loss=True,
        broker_transport_options={"visibility_timeout": vt},
        result_backend_transport_options={"visibility_timeout": vt},
        visibility_timeout=vt,
        worker_hijack_root_logger=False,
    )
    return app


settings = get_settings()
app = make_celery(settings)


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
    failing (it could not even record the error): the task is retried later and the job resumes.
    """
    from services.search.environment import job_environment
    from services.search.runner import run_job

    redelivered = bool((self.request.delivery_info or {}).get("redelivered"))
    worker_id = f"{self.request.hostname}:{self.request.id}"
    try:
        result = asyncio.run(run_job(job_id, job_environment(settings), worker_id=worker_id))
    except Exception as exc:
        log.exception("job %s: could not run or record it; retrying", job_id)
        raise self.retry(exc=exc, countdown=INFRA_RETRY_DELAY_S) from exc
    return {
        "job_id": job_id,
        "status": result.status,
        "stop_reason": result.stop_reason,
        "iterations_run": result.iterations_run,
        "redelivered": redelivered,
    }


def enqueue_job(celery_app: Celery, queue: str) -> Callable[[str], None]:
    """The ``enqueue`` callable of ``JobService``: send by task name (the API never imports the runner)."""

    def send(job_id: str) -> None:
        celery_app.send_task(TASK_NAME, args=[job_id], queue=queue)

    return send
