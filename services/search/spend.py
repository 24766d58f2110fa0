"""Model spend written to the job's row as each call returns, so a killed delivery's spend is counted.

A batch's calls reach ``model_calls`` and the job's token counters only when the batch commits
(``services.search.jobs.lifecycle``: one transaction per commit is what makes a resumed tree equal
a same-seed run). A worker killed mid-batch used to take that batch's spend with it. Now each
call's tokens are also added to ``jobs.pending_*`` as the call returns; the commit that takes the
call subtracts them again, and whatever is still pending when the next delivery claims the job
(or the job ends) moves to ``jobs.lost_*``: paid for, in no tree. ``prompt_tokens`` and
``completion_tokens`` stay the committed spend, the budget the search resumes with, so exact
resume holds; the API's ``cost.spent_tokens`` shows everything.

Writes go through one thread, in order, several calls per update when they return faster than
the database answers; ``flush`` (run by the commit, in its own thread) waits until every call
recorded so far is written, so a commit never subtracts what was not yet added. A failed write is
logged and dropped: the spend is then under-counted by those calls, never counted twice.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor

from services.search.jobs import CallRecord, JobLifecycle

log = logging.getLogger(__name__)


class SpendRecorder:
    """The call log's hook for one delivery of one job (see the module docstring)."""

    def __init__(self, lifecycle: JobLifecycle, job_id: str) -> None:
        self.lifecycle, self.job_id = lifecycle, job_id
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="spend")
        self._lock = threading.Lock()
        self._buffer: list[CallRecord] = []
        self._scheduled = False

    def __call__(self, record: CallRecord) -> None:
        with self._lock:
            self._buffer.append(record)
            if self._scheduled:
                return
            self._scheduled = True
        self._executor.submit(self._drain)

    def flush(self) -> None:
        """Block until every call recorded before this one is written (called off the event loop)."""
        self._executor.submit(lambda: None).result()

    def close(self) -> None:
        self._executor.shutdown(wait=True)

    def _drain(self) -> None:
        with self._lock:
            records, self._buffer, self._scheduled = self._buffer, [], False
        if not records:
            return
        try:
            self.lifecycle.add_pending(self.job_id, records)
        except Exception:
            log.warning("job %s: %d calls' spend not recorded", self.job_id, len(records), exc_info=True)
