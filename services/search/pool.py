"""The workers' prefork pool: a pool process killed while starting is replaced, not fatal.

Celery checks once, right after the pool has started, that no pool process has exited
(``did_start_ok``) and otherwise stops the whole worker for good ("Unrecoverable error:
WorkerLostError('Could not start worker processes')"). That guards against children that cannot
start at all (an import error), but it also took the worker down when one child was merely killed
at that moment (an OOM killer, an operator's ``kill``). Here such a child is logged and left to the
pool's own maintenance, which starts a replacement within seconds; children that keep dying are
still caught by billiard's restart limit (``RestartFreqExceeded``), which stops the worker.
"""

from __future__ import annotations

import logging

from celery.concurrency.prefork import TaskPool

log = logging.getLogger(__name__)


class ResilientTaskPool(TaskPool):
    def did_start_ok(self) -> bool:
        exited = self._pool._join_exited_workers()
        if exited:
            log.warning("%d pool process(es) exited while the pool started; replacing them", len(exited))
            self._pool.maintain_pool()
        return True
