"""The evaluation's Celery app and task: ``celery -A evaluation.worker worker -Q websynth.evaluation``.

Each episode is one task on the evaluation queue (``settings.eval.queue``), apart from the search
queue, so compose scales evaluation workers on their own. The app reads no settings at import:
its configuration is a promise Celery evaluates when it first reads it (``add_defaults``),
from ``WEBSYNTH_*`` then, and ``make_eval_celery(settings)`` builds a sender for given settings.

Delivery is at least once and an episode is safe to deliver twice: ``acks_late`` with
``reject_on_worker_lost`` puts a killed worker's episode back on the queue (RabbitMQ returns it
when the connection drops), prefetch 1 keeps a worker from holding episodes it is not playing,
and the worker skips an episode already stored (the unique key ``(run, task, seed, trial)``
settles a race). Each worker process launches one Chromium, on its first episode, and keeps it
(and the loaded policy) for every later episode. An episode whose policy could not answer (the
service down) is retried with a backoff up to ``settings.eval.max_attempts`` deliveries before it
is stored as errored; a database that is unreachable retries the task.
"""

from __future__ import annotations

import logging
from typing import Any

from celery import Celery, Task
from celery.signals import worker_process_shutdown, worker_shutdown
from sqlalchemy.exc import OperationalError

from common.settings import Settings, get_settings
from evaluation.store import EpisodeKey, RunNotFound
from evaluation.task import StopReason

log = logging.getLogger(__name__)

TASK_NAME = "websynth.evaluation.run_episode"
RETRY_DELAY_S = 10


def celery_config(settings: Settings) -> dict[str, Any]:
    return dict(
        broker_url=settings.broker_url,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        task_ignore_result=True,
        worker_prefetch_multiplier=1,
        task_default_queue=settings.eval.queue,
        task_serializer="json",
        accept_content=["json"],
        broker_connection_retry_on_startup=True,
        worker_cancel_long_running_tasks_on_connection_loss=True,
        worker_hijack_root_logger=False,
    )


def make_eval_celery(settings: Settings) -> Celery:
    """A Celery app for ``settings`` (the CLI sends episodes with one)."""
    app = Celery("websynth-evaluation", set_as_current=False)
    app.conf.update(celery_config(settings))
    return app


app = Celery("websynth-evaluation")
# A promise: evaluated when Celery first reads the configuration (a bad setting fails then, loudly).
app.add_defaults(lambda: celery_config(get_settings()))


_executor: Any = None


def executor() -> Any:
    """This process's executor: built on the first episode (after a prefork child has forked)."""
    global _executor
    if _executor is None:
        from common.db import make_engine, session_factory
        from evaluation.executor import EpisodeExecutor
        from evaluation.store import EvalStore

        settings = get_settings()
        _executor = EpisodeExecutor(settings, EvalStore(session_factory(make_engine(settings.database_url))))
    return _executor


@worker_process_shutdown.connect
@worker_shutdown.connect
def _close_executor(**_: Any) -> None:
    global _executor
    if _executor is not None:
        _executor.close()
        _executor = None


@app.task(bind=True, name=TASK_NAME, acks_late=True, reject_on_worker_lost=True, max_retries=None)
def run_episode_task(self: Task, run_id: str, task_id: str, seed: int, trial: int) -> dict[str, Any]:
    ex = executor()
    key = EpisodeKey(task_id, int(seed), int(trial))
    worker_id = f"{self.request.hostname}:{self.request.id}"
    try:
        run = ex.store.view(run_id)
        if ex.store.is_stored(run_id, key):
            return {"run_id": run_id, "stored": False, "skipped": True}
        episode, policy_seed = ex.run_trial(run, key)
        attempts = self.request.retries + 1
        if episode.stop_reason is StopReason.POLICY_ERROR and attempts < ex.settings.eval.max_attempts:
            log.warning("episode %s of run %s: %s; retrying", key, run_id, episode.error)
            raise self.retry(countdown=RETRY_DELAY_S * attempts)
        stored = ex.store_trial(run, episode, policy_seed, worker_id)
    except RunNotFound:
        log.error("episode %s: run %s does not exist (deleted?); dropped", key, run_id)
        return {"run_id": run_id, "stored": False, "skipped": True}
    except OperationalError as exc:  # the database is down: try the episode again later
        log.warning("episode %s of run %s: database unavailable; retrying", key, run_id)
        raise self.retry(exc=exc, countdown=RETRY_DELAY_S * 3) from exc
    return {"run_id": run_id, "stored": stored, "success": episode.success, "steps": len(episode.steps)}


def enqueue_episode(celery_app: Celery, queue: str) -> Any:
    """The ``send`` callable of ``evaluation.runner.submit``: by task name, to the queue."""

    def send(run_id: str, key: EpisodeKey) -> None:
        celery_app.send_task(TASK_NAME, args=[run_id, key.task_id, key.seed, key.trial], queue=queue)

    return send
