"""The Celery app of the search workers, alone in its module (Celery's own ``proj/celery.py``).

``celery -A services.search.celery_app worker`` (what ``websynth worker`` runs) imports this
module and the task module it includes (``services.search.worker``). Nothing reads the settings at
import: the module-level ``app`` takes them from ``WEBSYNTH_*`` when Celery first needs its
configuration, and the API builds its own sending app from the settings it was given
(``make_celery``). Delivery settings (why each is what it is) are in ``celery_config``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from celery import Celery

from common.settings import Settings, get_settings

TASK_NAME = "websynth.search.run_job"
TASK_MODULE = "services.search.worker"


def celery_config(settings: Settings) -> dict[str, Any]:
    """Delivery is at least once, and a job is safe to deliver twice:

    - ``acks_late`` + ``reject_on_worker_lost``: the message is acknowledged only when the task has
      returned, so a worker that dies (SIGKILL, OOM, a lost machine) leaves it unacknowledged.
    - The broker is RabbitMQ: it returns an unacknowledged message to the queue the moment the dead
      worker's connection drops, and another worker gets it at once. (A Redis broker would hold it
      for the whole visibility timeout, which must exceed the longest job: hours of a stalled job.)
    - ``visibility_timeout`` is still set, from ``search.visibility_timeout_s``, in all three places
      Celery reads it (celery#7651): it is what a Redis or SQS broker uses, and it must be longer
      than the longest job or a healthy job would be handed to a second worker while still
      running. On RabbitMQ the equivalent is the server's ``consumer_timeout`` (30 min by default
      in 3.8.15+): set it above the longest job in ``rabbitmq.conf`` as well.
    - ``worker_prefetch_multiplier=1``: a worker holds only the job it runs, so a long job never
      keeps a queued one waiting behind it while other workers are idle.
    - The redelivered job resumes from the tree in the database (``services.search.runner``), and
      a worker that lost its lease to a newer delivery stops writing (``jobs.lifecycle``).
    """
    vt = settings.search.visibility_timeout_s
    return {
        "broker_url": settings.broker_url,
        "result_backend": settings.redis_url,
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "worker_prefetch_multiplier": 1,
        "task_default_queue": settings.search.queue,
        "task_serializer": "json",
        "accept_content": ["json"],
        "result_serializer": "json",
        "result_expires": 24 * 3600,
        "task_track_started": True,
        "broker_connection_retry_on_startup": True,
        "worker_cancel_long_running_tasks_on_connection_loss": True,
        "broker_transport_options": {"visibility_timeout": vt},
        "result_backend_transport_options": {"visibility_timeout": vt},
        "visibility_timeout": vt,
        "worker_hijack_root_logger": False,
    }


def make_celery(settings: Settings) -> Celery:
    """A Celery app for ``settings``; the API uses one to send jobs, tests to send them by hand."""
    celery_app = Celery("websynth")
    celery_app.config_from_object(celery_config(settings))
    return celery_app


def enqueue_job(celery_app: Celery, queue: str) -> Callable[[str], None]:
    """The ``enqueue`` callable of ``JobService``: send by task name (the API never imports the runner)."""

    def send(job_id: str) -> None:
        celery_app.send_task(TASK_NAME, args=[job_id], queue=queue)

    return send


# The workers' app: configured from WEBSYNTH_* on first use, not now.
app = Celery("websynth", include=[TASK_MODULE])
app.add_defaults(lambda: celery_config(get_settings()))
