"""The Celery app of the search workers, alone in its module (Celery's own ``proj/celery.py``).

``celery -A services.search.celery_app worker`` (what ``websynth worker`` runs) imports this
module and the task module it includes (``services.search.worker``). Nothing reads the settings at
import: the module-level ``app`` takes them from ``WEBSYNTH_*`` when Celery first needs its
configuration, and the API builds its own sending app from the settings it was given
(``make_celery``). Delivery settings (why each is what it is) are in ``celery_config``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from celery import Celery

from common.settings import Settings, get_settings

log = logging.getLogger(__name__)

TASK_NAME = "websynth.search.run_job"
TASK_MODULE = "services.search.worker"
CONFIRM_TIMEOUT_S = 5.0  # how long a send waits for the broker's confirm before it is refused


def celery_config(settings: Settings) -> dict[str, Any]:
    """Delivery is at least once, and a job is safe to deliver twice:

    - ``acks_late`` + ``reject_on_worker_lost``: the message is acknowledged only when the task has
      returned, so a worker that dies (SIGKILL, OOM, a lost machine) leaves it unacknowledged.
    - The broker is RabbitMQ: it returns an unacknowledged message to the queue the moment the dead
      worker's connection drops, and another worker gets it at once. (A Redis broker would hold it
      for the whole visibility timeout, which must exceed the longest job: hours of a stalled job.)
    - ``visibility_timeout`` is still set, from ``search.visibility_timeout_s``, in the places
      Celery reads it (celery#7651): it is what a Redis or SQS broker uses, and it must be longer
      than the longest job or a healthy job would be handed to a second worker while still
      running. On RabbitMQ the equivalent is the server's ``consumer_timeout`` (30 min by default
      in 3.8.15+): set it above the longest job in ``rabbitmq.conf`` as well.
    - ``worker_prefetch_multiplier=1``: a worker holds only the job it runs, so a long job never
      keeps a queued one waiting behind it while other workers are idle.
    - The redelivered job resumes from the tree in the database (``services.search.runner``), and
      a worker that lost its lease to a newer delivery stops writing (``jobs.lifecycle``).

    Job state never depends on a result backend: there is none (``task_ignore_result``, no
    ``task_track_started``). Celery would otherwise write a STARTED record to Redis before the task
    runs, and a Redis outage blocked jobs there, ``queued`` forever; a sender would subscribe to
    the result's channel and hang on a down Redis. Results live in Postgres (the jobs table).

    Sends wait for the broker's publisher confirm (``confirm_publish``), so a submit answered 201
    is a job RabbitMQ took; a refused or unconfirmed publish raises at once, and connecting or
    retrying is bounded (a few seconds, never tens of seconds).
    """
    vt = settings.search.visibility_timeout_s
    return {
        "broker_url": settings.broker_url,
        "result_backend": None,
        "task_ignore_result": True,
        "task_track_started": False,
        "broker_connection_timeout": 3,
        "task_publish_retry": True,
        "task_publish_retry_policy": {
            "max_retries": 2,
            "interval_start": 0,
            "interval_step": 0.5,
            "interval_max": 1,
        },
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "worker_prefetch_multiplier": 1,
        # prefork, but a pool process killed while starting does not stop the worker (search.pool)
        "worker_pool": "services.search.pool:ResilientTaskPool",
        "task_default_queue": settings.search.queue,
        "task_serializer": "json",
        "accept_content": ["json"],
        "broker_connection_retry_on_startup": True,
        "worker_cancel_long_running_tasks_on_connection_loss": True,
        "broker_transport_options": {"visibility_timeout": vt, "confirm_publish": True},
        "visibility_timeout": vt,
        "worker_hijack_root_logger": False,
    }


def make_celery(settings: Settings) -> Celery:
    """A Celery app for ``settings``; the API uses one to send jobs, tests to send them by hand."""
    celery_app = Celery("websynth")
    celery_app.config_from_object(celery_config(settings))
    return celery_app


def enqueue_job(celery_app: Celery, queue: str) -> Callable[..., None]:
    """The ``enqueue`` callable of ``JobService``: send by task name (the API never imports the runner).

    ``message_id`` becomes the Celery task id, which the job row keeps: the claim refuses any other
    message for the job (an old copy the reconciler replaced).
    """

    def send(job_id: str, message_id: str | None = None) -> None:
        celery_app.send_task(
            TASK_NAME, args=[job_id], queue=queue, task_id=message_id, confirm_timeout=CONFIRM_TIMEOUT_S
        )

    return send


def ready_messages(celery_app: Celery, queue: str) -> int:
    """Messages waiting in ``queue`` (not yet handed to a worker); 0 when the queue does not exist.

    The reconciler's evidence that a queued job's message is gone: with one message prefetched per
    worker and acknowledged late, a job's message is either waiting here or held by the worker
    running it, so an empty queue and a job still ``queued`` past the grace period means the
    message was lost.
    """
    with celery_app.connection_for_write() as conn:
        conn.ensure_connection(max_retries=1, timeout=3)
        channel = conn.channel()
        try:
            return channel.queue_declare(queue=queue, passive=True).message_count
        except Exception as exc:  # NOT_FOUND closes the channel: no queue, no message
            if getattr(exc, "code", None) == 404:
                return 0
            raise
        finally:
            try:
                channel.close()
            except Exception:
                log.debug("channel already closed")


# The workers' app: configured from WEBSYNTH_* on first use, not now.
app = Celery("websynth", include=[TASK_MODULE])
app.add_defaults(lambda: celery_config(get_settings()))
